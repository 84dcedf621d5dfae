"""Golden results: every baseline's per-episode PTC and MSE on fixed seeds, pinned.

On ``tests/golden/tiny_port.csv`` (shipped, so this never skips) and, where ``../shared`` is
present, on the paper's two maps. A change to the world's rules or to a policy shows here as
numbers that moved; a change that means to move them regenerates the file and says why:

    python tests/test_golden.py --write
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from policies.evaluation import evaluate
from sim import WorldConfig, load_grid
from tests.conftest import ANCHOR_DIR

GOLDEN = Path(__file__).parent / "golden" / "baselines.json"
TINY = Path(__file__).parent / "golden" / "tiny_port.csv"
BASELINES = ("greedy", "greedy_authors_code", "pso", "lawn_mower", "random_walker", "random")
# map: (file, episodes, episode length); the tiny map's episodes are short, or every policy
# would clean it all and PTC would pin nothing
MAPS = {"tiny_port": (TINY, 6, 20), "acoruna_port": (ANCHOR_DIR / "acoruna_port.csv", 3, 150),
        "comb_port": (ANCHOR_DIR / "comb_port.csv", 3, 150)}
SEED = 3


def measure(path: Path, episodes: int, length: int) -> dict[str, dict[str, list[float]]]:
    """Each baseline's final PTC and MSE (paper) per episode: the paper's protocol and world,
    episodes of ``length`` steps."""
    grid = load_grid(path)
    config = WorldConfig.preset("paper", episode_length=length)
    out = {}
    for name in BASELINES:
        result = evaluate(grid, name, episodes=episodes, seed=SEED, config=config)
        out[name] = {"ptc": [float(x) for x in result.ptc[:, -1]],
                     "mse_paper": [float(x) for x in result.mse_paper[:, -1]]}
    return out


@pytest.mark.parametrize("map_name", sorted(MAPS))
def test_baselines_give_the_pinned_results(map_name: str) -> None:
    path, episodes, length = MAPS[map_name]
    if not path.is_file():
        pytest.skip(f"needs ../shared/anchor_maps/{path.name} (reference data, absent on a "
                    "user's machine)")
    pinned = json.loads(GOLDEN.read_text())[map_name]
    got = measure(path, episodes, length)
    for name in BASELINES:
        for metric in ("ptc", "mse_paper"):
            assert got[name][metric] == pytest.approx(pinned[name][metric], rel=1e-9,
                                                      abs=1e-12), (map_name, name, metric)


if __name__ == "__main__" and "--write" in sys.argv:
    golden = {name: measure(*spec) for name, spec in MAPS.items() if spec[0].is_file()}
    GOLDEN.write_text(json.dumps(golden, indent=1) + "\n")
    print(f"wrote {GOLDEN} ({', '.join(golden)})")
