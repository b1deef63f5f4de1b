"""The ``ngmodel`` command line (training, evaluation and downstream tasks)."""

from __future__ import annotations

import sys

COMMANDS: dict[str, str] = {}  # filled as the trainer, evaluator and downstream tasks land


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: ngmodel COMMAND [key=value ...]")
        print("commands: " + (", ".join(COMMANDS) if COMMANDS else "none yet (the trainer needs the dataset store)"))
        return 0
    print(f"ngmodel: error: unknown command {argv[0]!r}; commands: {', '.join(COMMANDS) or 'none yet'}",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
