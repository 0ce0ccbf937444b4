"""The ``spacemarl`` console script (and ``python -m spacemarl``).

``spacemarl --version`` prints the version; anything else is ``python -m spacemarl.run``'s command
line (Hydra overrides), e.g. ``spacemarl budget=smoke`` or ``spacemarl +experiment=table3_3``.
"""
from __future__ import annotations

import sys

from spacemarl import __version__


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] in (["--version"], ["-V"]):
        print(f"spacemarl {__version__}")
        return 0
    from spacemarl.run import main as run_main
    sys.argv = [sys.argv[0], *args]
    run_main()
    return 0


if __name__ == "__main__":
    sys.exit(main())
