"""A benchmark script's printed result, also kept in a file that starts with the command that made it."""

from __future__ import annotations

from pathlib import Path


def print_and_keep(summary: list[str], out: Path | None, command: str, lines: list[str] = ()) -> None:
    """Print ``summary``; with ``out``, write ``$ command``, the per-scene ``lines`` and the summary there."""
    print("\n".join(summary))
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(f"$ {command}\n" + "\n".join([*lines, *summary]) + "\n")


def add_physics_argument(parser, example: str = "friction_cone=elliptic impratio=10") -> None:
    """``--physics KEY=VALUE ...``: CellPhysics fields to change (mock_hardware/physics.py physics_with)."""
    parser.add_argument("--physics", nargs="*", default=[], metavar="KEY=VALUE",
                        help=f"CellPhysics fields to change, e.g. {example}")
