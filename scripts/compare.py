"""Compare two evaluations on their shared held-out seeds: paired exact McNemar test, Fisher's
exact test and a paired bootstrap interval of the difference, per skill and for the suite mean.

    python scripts/compare.py runs/a/eval runs/b/eval                # folders with episodes.jsonl
    python scripts/compare.py A/episodes.jsonl B/episodes.jsonl --names MoPA state-MLP --json out.json
    python scripts/compare.py runs/pick/eval+runs/place/eval runs/suite/eval   # an arm from several
                                                       # evaluations of disjoint skills, joined by +
    python scripts/compare.py runs/x_seeds/eval runs/y_seeds/eval   # seed sets: K vs K training seeds

Prints a markdown table (rates in percent, diff = A - B) and the tests it used. Evaluations of
different splits (val / test) are refused, and so are different episode seeds unless
--shared-only pairs on the seeds both ran. Seed sets (scripts/evaluate.py on a train.py
'seeds=[...]' run) are paired per training seed and episode (mopa_rl.eval.stats).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mopa_rl.eval.stats import compare_files, comparison_table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("a", help="episodes.jsonl of A (or its folder); several joined by +")
    parser.add_argument("b", help="episodes.jsonl of B (or its folder); several joined by +")
    parser.add_argument("--names", nargs=2, default=("A", "B"), metavar=("NAME_A", "NAME_B"))
    parser.add_argument("--reps", type=int, default=10_000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    parser.add_argument(
        "--shared-only",
        action="store_true",
        help="pair on the episode seeds both evaluated (default: different seeds are an error)",
    )
    args = parser.parse_args(argv)
    arms = [a.split("+") if "+" in a else a for a in (args.a, args.b)]
    try:
        rows, notes = compare_files(
            *arms, reps=args.reps, seed=args.seed, shared_only=args.shared_only
        )
    except (FileNotFoundError, ValueError) as err:
        print(f"compare.py: {err}", file=sys.stderr)
        return 2
    print(comparison_table(rows, *args.names))
    for note in notes:
        print(f"note: {note}")
    if args.json is not None:
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps({"a": args.a, "b": args.b, "rows": [r.to_dict() for r in rows],
                                   "notes": notes}, indent=1))  # fmt: skip
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
