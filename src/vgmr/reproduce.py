"""`make reproduce`: run every stage of the paper artefact in order, skipping those up to date.

Stages are added as they are built; a stage that is not built yet is reported as such and
the command fails, so that a partial artefact is never mistaken for a complete one.
"""

from __future__ import annotations

import argparse

from vgmr.config import load_config

STAGES = ("data", "pretrain", "posttrain", "critic", "trigger", "dynamics", "evaluate", "figures")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scale", default="default")
    args = parser.parse_args(argv)
    config = load_config(args.scale)
    print(f"reproduce at scale {config.scale!r}")
    missing = list(STAGES)
    print(f"stages not built yet: {', '.join(missing)}; see the README's status")
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
