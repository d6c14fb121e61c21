"""Command line: ``python -m bpm_jax demo [--out DIR]`` (also installed as ``bpm-jax``)."""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bpm-jax", description="Borehole propagation model (JAX)")
    sub = parser.add_subparsers(dest="command")
    d = sub.add_parser("demo", help="simulate the seed's step responses; write PNG and CSV files")
    d.add_argument("--out", default="bpm_out", help="output folder (default: bpm_out)")
    d.add_argument("--steps-per-unit", type=int, default=100)
    d.add_argument("--float32", action="store_true", help="run in float32 instead of float64")
    args = parser.parse_args(argv)
    if args.command != "demo":
        parser.print_help()
        return 2
    import jax

    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    from ._demo import run_demo

    paths = run_demo(args.out, steps_per_unit=args.steps_per_unit)
    for p in paths:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
