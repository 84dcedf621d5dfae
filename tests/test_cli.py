"""The trashfleet command line: eval output files, one-line errors, the dispatch table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from planner import cli
from sim.sitl.ports import free_port


@pytest.fixture
def tiny_map(tmp_path):
    """A small hand-made map CSV with a YAML sidecar (name and deployment cells)."""
    mask = np.ones((9, 11), int)
    mask[0, :] = mask[-1, :] = mask[:, 0] = mask[:, -1] = 0
    mask[2:6, 5] = 0
    path = tmp_path / "tiny.csv"
    np.savetxt(path, mask, fmt="%d", delimiter=",")
    sidecar = "name: tiny_port\ndeploy: [[1, 1], [3, 1], [5, 1], [7, 1]]\n"
    path.with_suffix(".yaml").write_text(sidecar)
    return path


def test_eval_random_writes_json_and_pngs(tiny_map, tmp_path, capsys) -> None:
    out, plots = tmp_path / "res" / "x.json", tmp_path / "plots"
    argv = [
        "eval", "--map", str(tiny_map), "--policy", "random", "--episodes", "3", "--seed", "2",
        "--set", "episode_length=10", "--out", str(out), "--plot", str(plots), "--no-progress",
    ]  # fmt: skip
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "random" in printed and "tiny_port" in printed and "amortised" in printed
    data = json.loads(out.read_text())
    assert data["policies"] == ["random"] and data["paper_rows"] == []
    result = data["results"][0]
    assert np.asarray(result["ptc"]).shape == (3, 11)
    assert np.asarray(result["mse_paper"]).shape == (3, 11)
    assert result["config"]["episode_length"] == 10
    pngs = sorted(p.name for p in plots.glob("*.png"))
    assert pngs == ["tiny_port_curves.png", "tiny_port_random_paths.png"]
    assert all((plots / p).stat().st_size > 10_000 for p in pngs)


def test_eval_on_the_authors_episodes_says_so_in_the_table_and_the_json(tiny_map, tmp_path,
                                                                           capsys) -> None:
    out = tmp_path / "authors.json"
    argv = ["eval", "--map", str(tiny_map), "--policy", "greedy", "--episodes", "3",
            "--episodes-from", "authors", "--set", "episode_length=10", "--out", str(out),
            "--no-progress"]
    assert cli.main(argv) == 0
    assert "the authors' episodes" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["episodes_from"] == "authors" and data["rows"][0]["episodes_from"] == "authors"
    assert cli.main([*argv[:-3], "--out", str(tmp_path / "ours.json"), "--episodes-from", "ours",
                     "--no-progress"]) == 0
    ours = json.loads((tmp_path / "ours.json").read_text())
    assert ours["results"][0]["totals"] != data["results"][0]["totals"]
    # --seed 5 --authors-seed 3: the same worlds as seed 3's, other draws of our streams
    again = tmp_path / "again.json"
    assert cli.main([*argv[:-3], "--seed", "5", "--authors-seed", "3", "--out", str(again),
                     "--no-progress"]) == 0
    again_data = json.loads(again.read_text())
    assert again_data["authors_seed"] == 3 and again_data["seed"] == 5
    assert again_data["results"][0]["totals"] == data["results"][0]["totals"]
    assert again_data["results"][0]["starts"] == data["results"][0]["starts"]
    capsys.readouterr()
    for extra, why in ((["--authors-seed", "3"], "add --episodes-from authors"),
                       (["--episodes-from", "authors", "--authors-seed", "-1"], "non-negative"),
                       (["--suite", "heldout", "--episodes-from", "authors"], "drop --episodes-from")):
        code = cli.main(["eval", "--map", str(tiny_map), *extra, "--no-progress"])
        err = capsys.readouterr().err
        assert code == 2 and why in err and len(err.strip().splitlines()) == 1, err


def test_bad_map_path_is_a_one_line_error(tmp_path, capsys) -> None:
    code = cli.main(["eval", "--map", str(tmp_path / "missing.csv"), "--policy", "random"])
    err = capsys.readouterr().err
    assert code == 2
    assert "missing.csv" in err and "does not exist" in err and "expected" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_a_map_too_big_for_memory_is_refused_before_any_table_is_built(tmp_path, capsys,
                                                                        monkeypatch) -> None:
    big = tmp_path / "big.csv"
    big.write_text("\n".join([",".join(["1"] * 300)] * 300) + "\n")
    monkeypatch.setenv("TRASHFLEET_SITE_MEMORY_LIMIT", "20MiB")
    assert cli.main(["eval", "--map", str(big), "--policy", "random", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "map 'big' (300 x 300 cells, 100 episodes at once) needs about" in err
    assert "over the 20.0 MiB limit ($TRASHFLEET_SITE_MEMORY_LIMIT)" in err and "(--batch)" in err
    assert cli.main(["train", "--map", str(big), "--out", str(tmp_path / "run"),
                     "--budget", "5s"]) == 2
    assert "32 episodes at once" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    monkeypatch.setenv("TRASHFLEET_SITE_MEMORY_LIMIT", "4GiB")  # the same map fits a higher limit
    assert cli.main(["eval", "--map", str(big), "--policy", "random", "--episodes", "1",
                     "--no-progress", "--out", str(tmp_path / "r.json"), "--set",
                     "episode_length=2"]) == 0


def test_bad_map_content_and_unknown_policy(tiny_map, tmp_path, capsys) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("1,1,1\n1,7,1\n")
    assert cli.main(["eval", "--map", str(bad), "--policy", "random"]) == 2
    err = capsys.readouterr().err
    assert "cell (row 1, col 1) is 7; expected 0 (land) or 1 (water)" in err
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    assert cli.main(["eval", "--map", str(empty), "--policy", "random"]) == 2
    assert "empty.csv is empty (expected rows" in capsys.readouterr().err
    sidecar_map = tmp_path / "side.csv"
    sidecar_map.write_text("1,1\n1,1\n")
    for sidecar, expected in (("deploy: [[a, b]]\n", "deploy must be a list of [row, col]"),
                              (": : :\n  - [", "side.yaml is not readable YAML"),
                              ("- just a list\n", "expected a mapping (name, deploy)")):
        (tmp_path / "side.yaml").write_text(sidecar)
        assert cli.main(["eval", "--map", str(sidecar_map), "--policy", "random"]) == 2
        err = capsys.readouterr().err
        assert expected in err and len(err.strip().splitlines()) == 1, err
    assert cli.main(["eval", "--map", str(tiny_map), "--policy", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown policy 'nope'" in err and "random" in err
    assert cli.main(["eval", "--map", str(tiny_map), "--set", "episode_length=-1"]) == 2
    assert "episode_length" in capsys.readouterr().err


def test_commands_are_a_dispatch_table(monkeypatch, capsys) -> None:
    monkeypatch.setattr(cli, "COMMANDS", dict(cli.COMMANDS))

    def configure(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--n", type=int, default=1)

    def run(args: argparse.Namespace) -> int:
        print(f"hello {args.n}")
        return 0

    cli.register("hello", "say hello", configure, run)
    assert cli.main(["hello", "--n", "4"]) == 0
    assert capsys.readouterr().out.strip() == "hello 4"
    assert cli.main([]) == 2
    assert "eval" in capsys.readouterr().err


def test_train_then_eval_the_checkpoint_then_resume(tiny_map, tmp_path, capsys) -> None:
    run = tmp_path / "run"
    world = ["--set", "episode_length=20", "--set", "trash_mean=6", "--set", "trash_std=1"]
    argv = ["train", "--map", str(tiny_map), "--variant", "greedy-guided", "--budget", "6s",
            "--out", str(run), "--envs", "4", "--buffer", "2000", "--eval-every", "3s", *world]
    assert cli.main(argv) == 0
    for name in ("best.pt", "best.json", "last.pt", "train_state.pt", "log.csv", "learning_curve.png"):
        assert (run / name).is_file(), name
    meta = json.loads((run / "best.json").read_text())
    assert meta["grid"] == "tiny_port" and meta["variant"] == "greedy-guided"
    assert meta["env_steps"] > 0 and meta["world"]["episode_length"] == 20
    out = tmp_path / "eval.json"
    argv = ["eval", "--map", str(tiny_map), "--policy", "dddql", "--checkpoint", str(run / "best.pt"),
            "--episodes", "3", "--out", str(out), "--no-progress", *world]
    assert cli.main(argv) == 0
    assert "dddql:best" in capsys.readouterr().out
    assert json.loads(out.read_text())["policies"] == ["dddql:best"]


def test_resume_continues_the_counters(tiny_map, tmp_path) -> None:
    run = tmp_path / "run"
    base = ["train", "--map", str(tiny_map), "--variant", "plain", "--out", str(run), "--envs", "4",
            "--buffer", "2000", "--set", "episode_length=20", "--eval-every", "100s"]
    assert cli.main([*base, "--budget", "3s"]) == 0
    first = json.loads((run / "last.json").read_text())
    assert cli.main([*base, "--budget", "6s", "--resume"]) == 0
    second = json.loads((run / "last.json").read_text())
    assert second["env_steps"] > first["env_steps"] and second["updates"] >= first["updates"]
    # the resumed run carries the first one's clock on (its budget is the total, not a new one)
    assert second["training_wall_seconds"] > first["training_wall_seconds"]


def test_a_fresh_train_into_a_run_folder_is_refused_and_changes_nothing(tiny_map, tmp_path,
                                                                          capsys) -> None:
    run = tmp_path / "run"
    argv = ["train", "--map", str(tiny_map), "--variant", "plain", "--out", str(run), "--envs", "4",
            "--buffer", "2000", "--set", "episode_length=20", "--eval-every", "100s",
            "--budget", "2s"]
    assert cli.main(argv) == 0
    before = {f.name: f.read_bytes() for f in run.iterdir() if f.is_file()}
    capsys.readouterr()
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds a training run" in err[0] and "--resume" in err[0], err
    assert {f.name: f.read_bytes() for f in run.iterdir() if f.is_file()} == before
    # a run stopped before its first checkpoint has nothing to resume: the message says so
    (run / "train_state.pt").unlink()
    assert cli.main(argv) == 2
    assert "saved no state to resume" in capsys.readouterr().err


def test_a_fine_tune_takes_its_init_checkpoints_network_shape(tiny_map, tmp_path, capsys):
    from policies.dddql.checkpoint import load_checkpoint

    base = ["train", "--map", str(tiny_map), "--variant", "plain", "--envs", "4", "--buffer", "2000",
            "--set", "episode_length=20", "--eval-every", "100s", "--budget", "2s"]
    assert cli.main([*base, "--out", str(tmp_path / "a"), "--scalar-set", "move-hints",
                     "--hidden", "32", "--channels", "8"]) == 0
    start = str(tmp_path / "a" / "best.pt")
    assert cli.main([*base, "--out", str(tmp_path / "b"), "--init", start]) == 0
    tuned = load_checkpoint(tmp_path / "b" / "last.pt").networks["scout"].config
    assert dict(tuned) == {"channels": 8, "hidden": 32, "scalar_set": "move-hints"}
    capsys.readouterr()
    # a shape given on the command line is a check: one that differs is refused, one line
    assert cli.main([*base, "--out", str(tmp_path / "c"), "--init", start,
                     "--scalar-set", "base"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scalar-set" in err[0], err
    assert cli.main([*base, "--out", str(tmp_path / "d"), "--init", str(tmp_path / "none.pt")]) == 2
    assert "--init" in capsys.readouterr().err


def test_train_into_a_file_is_one_line_and_leaves_it(tiny_map, tmp_path, capsys) -> None:
    target = tmp_path / "notes.txt"
    target.write_text("mine")
    assert cli.main(["train", "--map", str(tiny_map), "--out", str(target), "--budget", "1s"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a file, not a run folder" in err[0], err
    assert target.read_text() == "mine"


def test_train_errors_are_one_line(tiny_map, tmp_path, capsys) -> None:
    assert cli.main(["train", "--map", str(tiny_map), "--out", str(tmp_path), "--budget", "soon"]) == 2
    assert "argument --budget: expects a duration" in capsys.readouterr().err
    assert cli.main(["train", "--map", str(tiny_map), "--out", str(tmp_path / "x"), "--resume"]) == 2
    assert "no train_state.pt" in capsys.readouterr().err


def test_train_on_a_site_takes_its_grid_and_fleet(tmp_path, capsys) -> None:
    site = Path(__file__).parents[1] / "field_configs" / "plymouth_sound.yaml"
    run = tmp_path / "run"
    assert cli.main(["train", "--site", str(site), "--out", str(run), "--budget", "3s",
                     "--envs", "2", "--buffer", "1000", "--eval-episodes", "2"]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["map"] == str(site)
    # 51 m cameras fused over the paper's 4-cell discs (planner.site_grid.fused_radius_cells)
    assert config["world"] | {"n_scouts": 2, "n_cleaners": 2, "scout_radius": 4.042893219} == config["world"]
    assert json.loads((run / "best.json").read_text())["grid"] == "plymouth-sound"
    for argv, says in ((["--map", "m.csv", "--site", str(site)], "not both"),
                       ([], "give --map"), (["--map", "generated:0"], "N >= 1")):
        assert cli.main(["train", *argv, "--out", str(tmp_path / "x")]) == 2
        assert says in capsys.readouterr().err


def test_eval_on_a_site_takes_its_grid_fleet_and_mission_length(tmp_path, capsys) -> None:
    shipped = Path(__file__).parents[1] / "field_configs" / "plymouth_sound.yaml"
    # a third scout, so the site's fleet (3 + 2) differs from the paper's world (2 + 2)
    extra = ('  - {id: scout-3, team: scout, mavlink: "udpin:127.0.0.1:14590", sysid: 5,\n'
             '     speed_mps: 1.5, camera_radius_m: 51.0}\n')
    text = shipped.read_text().replace("  - {id: cleaner-1,", extra + "  - {id: cleaner-1,", 1)
    site = tmp_path / "three_scouts.yaml"
    site.write_text(text.replace("steps: 150", "steps: 12"))
    out = tmp_path / "res.json"
    argv = ["eval", "--map", str(site), "--policy", "random", "--episodes", "2", "--out",
            str(out), "--no-progress"]
    assert cli.main(argv) == 0
    result = json.loads(out.read_text())["results"][0]
    assert (result["config"]["n_scouts"], result["config"]["n_cleaners"]) == (3, 2)
    assert result["config"]["episode_length"] == 12
    assert np.asarray(result["ptc"]).shape == (2, 13)
    assert "plymouth-sound" in capsys.readouterr().out
    # --set still has the last word over the site's values
    assert cli.main([*argv, "--set", "episode_length=5"]) == 0
    assert json.loads(out.read_text())["results"][0]["config"]["episode_length"] == 5


def test_the_train_command_line_is_generated_from_train_config() -> None:
    """One declaration per knob: every TrainConfig field is an option with its help text, and
    what is parsed is what the run gets."""
    import dataclasses

    from planner.cli.train import train_config
    from policies.dddql.train_config import TrainConfig

    parser = cli.build_parser()
    train = parser._subparsers._group_actions[0].choices["train"]
    options = {a.dest: a for a in train._actions}
    for f in dataclasses.fields(TrainConfig):
        if f.name != "world":
            assert f.name in options and f.metadata["help"] in options[f.name].help, f.name
    args = parser.parse_args(["train", "--map", "m.csv", "--out", "o", "--gamma", "0.9",
                              "--envs", "4", "--budget", "1h30m", "--no-replay-save"])
    cfg = train_config(args, world={})
    assert (cfg.gamma, cfg.n_envs, cfg.budget_seconds, cfg.save_replay) == (0.9, 4, 5400.0, False)
    assert cfg.lr_end == cfg.lr  # unset: constant learning rate
    assert dataclasses.replace(cfg, gamma=0.99, n_envs=32, budget_seconds=7200.0,
                               save_replay=True, map="", out="runs/dddql") == TrainConfig()


POND = __import__("pathlib").Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"


def test_sim_then_replay(tmp_path, capsys) -> None:
    out = tmp_path / "mission"
    argv = ["sim", "--site", str(POND), "--steps", "4", "--speedup", "100", "--out", str(out),
            "--no-progress"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "4 steps (completed)" in printed and "PTC" in printed
    # the command's log handlers went with it: planner.log is closed, nothing later writes to
    # this command's stderr
    import logging

    assert not [h for h in logging.getLogger().handlers if getattr(h, "_trashfleet", False)]
    assert (out / "planner.log").is_file()
    report = json.loads((out / "report.json").read_text())
    assert report["steps"] == 4 and 0 <= report["ptc"] <= 100
    assert cli.main(["replay", str(out / "mission.jsonl"), "--png", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").is_file() and "test-pond: 4 steps" in capsys.readouterr().out


def test_sim_flies_the_policy_given_on_the_command_line(tmp_path, capsys) -> None:
    out = tmp_path / "mission"
    argv = ["sim", "--site", str(POND), "--steps", "2", "--speedup", "100", "--out", str(out),
            "--no-progress", "--policy", "random_walker"]
    assert cli.main(argv) == 0
    assert json.loads((out / "report.json").read_text())["policy"] == "random_walker"
    capsys.readouterr()
    assert cli.main(["sim", "--site", str(POND), "--policy", "boat=greedy"]) == 2
    assert "expected a team (scout or cleaner)" in capsys.readouterr().err
    assert cli.main(["sim", "--site", str(POND), "--policy", "cleaner=dddql:nope"]) == 2
    assert "--policy cleaner=dddql:nope: expected 'dddql:' and a shipped" in capsys.readouterr().err


def test_sim_and_replay_errors_are_one_line(tmp_path, capsys) -> None:
    bad = tmp_path / "site.yaml"
    bad.write_text("name: x\ncell_size_m: -3\n")
    assert cli.main(["sim", "--site", str(bad)]) == 2
    assert "cell_size_m" in capsys.readouterr().err
    log = tmp_path / "m.jsonl"
    log.write_text("not json\n")
    assert cli.main(["replay", str(log)]) == 2
    assert "m.jsonl:1" in capsys.readouterr().err


# -- mission commands: one-line errors for what a user can fix --------------------------------
POND = __import__("pathlib").Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"


def _pond_on_ports(tmp_path, zenoh_port: int, mavlink_port: int):
    """The test pond with the planner listening on ``zenoh_port`` and boat 1 on ``mavlink_port``."""
    text = POND.read_text().replace('connect: ["tcp/127.0.0.1:7457"]',
                                    f'listen: ["tcp/127.0.0.1:{zenoh_port}"]')
    text = text.replace("udpin:127.0.0.1:14650", f"udpin:127.0.0.1:{mavlink_port}")
    site = tmp_path / "pond.yaml"
    site.write_text(text)
    return site


def test_sim_on_a_zenoh_port_in_use_is_one_line_exit_2(tmp_path, capsys):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        site = _pond_on_ports(tmp_path, taken.getsockname()[1], free_port())
        status = cli.main(["sim", "--site", str(site), "--site-ports", "--steps", "2",
                           "--no-progress", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and err[0].startswith("trashfleet sim: error: Zenoh:")
    assert "Address already in use" in err[0] and "planner.log" in err[0]


def test_sim_on_a_mavlink_port_in_use_is_one_line_exit_2(tmp_path, capsys):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        site = _pond_on_ports(tmp_path, free_port(), taken.getsockname()[1])
        status = cli.main(["sim", "--site", str(site), "--site-ports", "--steps", "2",
                           "--no-progress", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2, err
    assert len(err) == 1 and "Address already in use" in err[0], err
    log = (tmp_path / "run" / "mission.jsonl").read_text().splitlines()
    assert json.loads(log[-1])["reason"].startswith("error: ")  # the end record says why


def test_sim_with_a_damaged_fleet_file_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "fleet.pt"
    bad.write_bytes(b"not a checkpoint")
    status = cli.main(["sim", "--site", str(POND), "--policy", str(bad), "--steps", "1",
                       "--no-progress", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and f"cannot read checkpoint {bad}" in err[0], err


def test_resume_without_a_saved_state_is_one_line_exit_2(tmp_path, capsys):
    status = cli.main(["sim", "--resume", str(tmp_path), "--site", str(POND), "--no-progress"])
    assert status == 2
    assert "no state.npz there" in capsys.readouterr().err


def test_replay_renders_the_valid_part_of_a_cut_log_and_says_what_it_skipped(tmp_path, capsys):
    from planner.mission_log import MissionLog

    path = tmp_path / "mission.jsonl"
    with MissionLog(path) as log:
        log.header(site="pond", mask=["0110", "1111"], vehicles=[{"id": "a", "team": "scout"}],
                   steps=10, policy="greedy")
        for step in range(3):
            log.step(step=step, nodes=[[1, step]], targets=[[1, step + 1]], present=[True])
    with open(path, "ab") as f:
        f.write(b'{"type": "step", "step": 3, "no')
    assert cli.main(["replay", str(path), "--png", str(tmp_path / "m.png")]) == 0
    captured = capsys.readouterr()
    assert "pond: 3 steps, no end record" in captured.out
    assert "skipped 1 unreadable line (5: cut short" in captured.err
    assert (tmp_path / "m.png").stat().st_size > 1000


def test_sim_on_an_endpoint_off_loopback_is_a_site_error_or_one_line(tmp_path, capsys):

    site = _pond_on_ports(tmp_path, 7457, free_port())
    text = site.read_text().replace("tcp/127.0.0.1:7457", "tcp/10.9.9.9:7457")
    site.write_text(text)
    assert cli.main(["sim", "--site", str(site), "--site-ports", "--steps", "2",
                     "--no-progress", "--out", str(tmp_path / "a")]) == 2
    assert "set allow_remote: true" in capsys.readouterr().err
    # allowed, but not an address of this machine: zenoh cannot listen there
    site.write_text(text.replace("listen:", "allow_remote: true\n  listen:"))
    assert cli.main(["sim", "--site", str(site), "--site-ports", "--steps", "2",
                     "--no-progress", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("trashfleet sim: error: Zenoh:"), err


def test_eval_no_escape_scores_the_networks_alone_and_says_so(tiny_map, tmp_path) -> None:
    out = tmp_path / "res.json"
    argv = ["eval", "--map", str(tiny_map), "--policy", "dddql", "--checkpoint",
            "scenario_A_greedy-guided", "--episodes", "2", "--set", "episode_length=5",
            "--out", str(out), "--no-progress"]
    assert cli.main(argv) == 0
    assert json.loads(out.read_text())["policies"] == ["dddql:scenario_A_greedy-guided"]
    assert cli.main([*argv, "--no-escape"]) == 0
    assert json.loads(out.read_text())["policies"] == ["dddql:scenario_A_greedy-guided (no escape)"]
