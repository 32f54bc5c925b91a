"""Train the frontends' networks: ``python -m frontends.train TARGET [--seed N] [--out PATH]``.

Each target simulates its own data from the seed and writes its weights into
``frontends/models/`` (or ``--out``), so a run reproduces the shipped file.

Example: python -m frontends.train sonar --seed 0
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path


def _sonar(seed: int, out: Path | None) -> Path:
    from frontends.sonar_training import train_sonar

    return train_sonar(seed=seed, out=out)


def _stereo(seed: int, out: Path | None) -> Path:
    from frontends.stereo_training import train_stereo

    return train_stereo(seed=seed, out=out)


# One entry per trainable frontend: name -> train(seed, out) -> weights path.
TARGETS: dict[str, Callable[[int, Path | None], Path]] = {"sonar": _sonar, "stereo": _stereo}


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="python -m frontends.train", description=__doc__)
    parser.add_argument("target", choices=sorted(TARGETS), help="which network to train")
    parser.add_argument("--seed", type=int, default=0, help="seed of the data and the training")
    parser.add_argument("--out", type=Path, default=None, help="weights file (default: shipped)")
    args = parser.parse_args(argv)
    TARGETS[args.target](args.seed, args.out)


if __name__ == "__main__":
    main()
