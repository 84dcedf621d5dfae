"""Cost of the shipped DDDQL network against the paper's, measured in the same run.

Prints, on one CPU thread (torch.set_num_threads(1)):
  - ms per batch-128 double-DQN update (online forward+backward, online and target forward
    on the next states, Adam step) for our network and for the paper's 37 M-parameter one;
  - ms per fleet decision (2 scouts + 2 cleaners: features + both teams' forward + masking)
    of each shipped policy at E = 1 on its anchor map, with its parts, against the same policy
    on the torch networks, and the paper network's four batch-1 forward passes: the median of
    the best of several interleaved rounds (the machine is shared; the spread is printed);
  - training throughput of a short real run (env steps/s and updates/s).

    python benchmarks/dddql_bench.py [--map ../shared/anchor_maps/comb_port.csv] [--train-seconds 60]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torch import nn

from policies.dddql.checkpoint import load_checkpoint
from policies.dddql.features import build_features, n_scalars
from policies.dddql.inference import one_blas_thread, team_q_values, torch_q
from policies.dddql.network import DuelingQNet
from policies.dddql.policy import DDDQLPolicy, checkpoints_for_grid
from policies.dddql.train import Trainer
from policies.dddql.train_config import TrainConfig
from sim import CleanupEnv, WorldConfig, load_grid
from sim.moves import pick_best

DEFAULT_MAP = Path(__file__).resolve().parents[2] / "shared" / "anchor_maps" / "comb_port.csv"


class PaperNet(nn.Module):
    """The authors' architecture as docs/world.md describes it (full 6 x 62 x 46 input)."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(6, 64, 3), nn.ReLU(), nn.Conv2d(64, 32, 3), nn.ReLU(),
            nn.Conv2d(32, 16, 3), nn.ReLU(), nn.Flatten(),
        )
        flat = 16 * 56 * 40  # 35,840
        self.mlp = nn.Sequential(nn.Linear(flat, 1024), nn.ReLU(), nn.Linear(1024, 256), nn.ReLU(),
                                 nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU())
        self.value, self.advantage = nn.Linear(256, 1), nn.Linear(256, 8)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.mlp(self.features(x))
        a = self.advantage(h)
        return self.value(h) + a - a.mean(1, keepdim=True)


def time_update(net: nn.Module, make_inputs, repeats: int) -> float:
    """Median ms of one double-DQN update on a batch of 128."""
    target = DuelingQNet(**net.config) if isinstance(net, DuelingQNet) else type(net)()
    target.load_state_dict(net.state_dict())
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    times = []
    for _ in range(repeats + 1):
        s, s2 = make_inputs(), make_inputs()
        t0 = time.perf_counter()
        q = net(*s)[:, 0]
        with torch.no_grad():
            best = net(*s2).argmax(1, keepdim=True)
            y = 0.99 * target(*s2).gather(1, best)[:, 0]
        loss = nn.functional.smooth_l1_loss(q, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times[1:])


class DecisionTimer:
    """Times full fleet decisions of a shipped policy at E = 1 on its map, round by round
    (rounds of several policies interleave, so a burst of load on the shared machine hits them
    alike): the decision path (numpy copy of the networks) and, as the same-run baseline, the
    torch networks; and the decision path's parts (features, Q-values, masking)."""

    KEYS = ("decision", "torch", "features", "q", "masking")

    def __init__(self, grid, checkpoint: str):
        self.policy = DDDQLPolicy(seed=0, checkpoint=checkpoint)
        self.baseline = DDDQLPolicy(seed=0, checkpoint=checkpoint)
        torch_nets = {name: torch_q(net, one_thread=True) for name, net in self.baseline.networks.items()}
        self.baseline.fleet_q = lambda features, team: team_q_values(torch_nets, features, team)
        self.env = CleanupEnv(grid, WorldConfig(), n_envs=1, with_rewards=False)
        self.env.reset([0])
        self.episodes = 0
        self.rounds: list[dict[str, float]] = []

    def round(self, decisions: int) -> None:
        """Time ``decisions`` more steps of the episode stream; keep the round's medians (ms)."""
        policy, env = self.policy, self.env
        times: dict[str, list[float]] = {k: [] for k in self.KEYS}
        for _ in range(decisions):
            state = env.state
            t0 = time.perf_counter()
            actions = policy.act(state)
            t1 = time.perf_counter()
            self.baseline.act(state)
            t2 = time.perf_counter()
            with one_blas_thread():  # as act() runs them
                features = build_features(state, policy.episode_length, with_valid=False,
                                          scalar_set=policy.scalar_set)
                t3 = time.perf_counter()
                q = policy.fleet_q(features, state.fleet.team)
                t4 = time.perf_counter()
                state.decide(lambda agent, allowed, _t, q=q: pick_best(q[:, agent], allowed, policy.rng))
                t5 = time.perf_counter()
            for key, dt in zip(self.KEYS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                times[key].append(dt * 1e3)
            env.step(actions)
            if env.done[0]:
                self.episodes += 1
                env.reset([self.episodes])
        self.rounds.append({key: statistics.median(values) for key, values in times.items()})

    def best_round(self) -> dict[str, float]:
        """The round with the lowest decision median (the least disturbed by other load)."""
        return min(self.rounds, key=lambda r: r["decision"])


def time_paper_decision(net: PaperNet, repeats: int) -> float:
    x = torch.rand(1, 6, 62, 46)
    times = []
    with torch.inference_mode():
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _agent in range(4):
                net(x)
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def training_throughput(grid, seconds: float, scalar_set: str) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as out:
        cfg = TrainConfig(map=str(grid.name), out=out, budget_seconds=seconds, buffer=50_000,
                          scalar_set=scalar_set,
                          prefill_share=0.1, eval_every_seconds=1e9, checkpoint_every_seconds=1e9,
                          save_replay=False, eval_episodes=4)
        trainer = Trainer(grid, cfg, log=lambda _l: None)
        trainer.run()
        p = trainer.progress
        learn_start = p.elapsed
        return p.env_steps / p.elapsed, p.updates / max(learn_start, 1e-9)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--map", default=str(DEFAULT_MAP))
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds of decision timing")
    parser.add_argument("--train-seconds", type=float, default=60.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    grid = load_grid(args.map)
    # the shipped network's shape (its scalar set included), freshly initialised
    config = load_checkpoint("scenario_A_greedy-guided").networks["scout"].config
    ours = DuelingQNet(**config)
    scalars_per_agent = n_scalars(config["scalar_set"])
    paper = PaperNet()
    n_ours = sum(p.numel() for p in ours.parameters())
    n_paper = sum(p.numel() for p in paper.parameters())
    print(f"parameters: ours {n_ours:,}, paper {n_paper:,} ({n_paper / n_ours:.0f}x)")

    def our_inputs():
        return torch.randint(0, 256, (128, 18, 15, 15), dtype=torch.uint8), torch.rand(128, scalars_per_agent)

    def paper_inputs():
        return (torch.rand(128, 6, 62, 46),)

    ours_ms = time_update(ours, our_inputs, args.repeats)
    paper_ms = time_update(paper, paper_inputs, max(3, args.repeats // 10))
    print(f"batch-128 update: ours {ours_ms:.1f} ms, paper {paper_ms:.0f} ms "
          f"(ours is {paper_ms / ours_ms:.0f}x cheaper)")
    paper_decision = time_paper_decision(paper, args.repeats)
    timers = {}
    for map_path in sorted(DEFAULT_MAP.parent.glob("*.csv")):
        anchor = load_grid(map_path)
        for checkpoint in checkpoints_for_grid(anchor.name):
            timers[checkpoint] = DecisionTimer(anchor, checkpoint)
    for _ in range(args.rounds):
        for timer in timers.values():
            timer.round(args.repeats * 40 // args.rounds)
    for checkpoint, timer in timers.items():
        best = timer.best_round()
        medians = sorted(r["decision"] for r in timer.rounds)
        scalar_set = timer.policy.scalar_set
        print(f"fleet decision (4 agents, E=1, shipped {checkpoint} on its map, {scalar_set} "
              f"scalars): {best['decision']:.3f} ms median in the best of {args.rounds} "
              f"interleaved rounds of {args.repeats * 40 // args.rounds} (round medians "
              f"{medians[0]:.3f}-{medians[-1]:.3f} ms; that round's features "
              f"{best['features']:.3f}, Q-values {best['q']:.3f}, masking {best['masking']:.3f}, "
              f"parts timed separately); with the torch networks instead of their numpy copy "
              f"{best['torch']:.3f} ms ({best['torch'] / best['decision']:.2f}x); paper network "
              f"forward only {paper_decision:.1f} ms ({paper_decision / best['decision']:.0f}x)")
    steps, updates = training_throughput(grid, args.train_seconds, config["scalar_set"])
    print(f"training ({args.train_seconds:.0f} s incl. greedy prefill, 32 envs): {steps:,.0f} env steps/s, "
          f"{updates:.1f} updates/s per team (averaged over the whole run)")


if __name__ == "__main__":
    main()
