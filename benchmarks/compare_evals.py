"""Two verifiers (or any two policies) episode by episode: paired differences of lerobot-eval runs.

Each ``--base`` / ``--new`` folder is one evaluation written by ``lerobot-vital-experiment`` (its
``<root>/<task>/<eval_name>``, with ``<method>/<goal>.episodes.jsonl``); the i-th ``--new`` is paired with
the i-th ``--base``, episode by episode (same goal and seed), and the pairs of every folder are pooled
in the last row. Prints, per outcome, both means and the mean paired difference with its standard error
(percentage points), and writes the table as JSON. ``--base_method`` compares two methods (ViTaL
against visual lookahead, say) on the same episodes.

    python benchmarks/compare_evals.py --method vital \\
        --base <root>/wipe/eval_bundle_s100000 <root>/wipe/eval_bundle_s100010 \\
        --new <root>/wipe/eval_r3_s100000 <root>/wipe/eval_r3_s100010 \\
        --output benchmarks/results/diagnostics/compare_wipe_vital.json
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    from lerobot_vital.experiment.diagnostics import print_markdown_table, write_json
    from lerobot_vital.experiment.report import PAIRED_KEYS, eval_episodes, paired_differences

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--base", nargs="+", required=True, help="evaluation folders of the reference")
    parser.add_argument("--new", nargs="+", required=True, help="evaluation folders compared with them")
    parser.add_argument("--method", default="vital", help="method folder inside each evaluation")
    parser.add_argument(
        "--base_method", default=None, help="method folder inside the --base evaluations (default: --method)"
    )
    parser.add_argument("--output", default=None, help="JSON path (default: print only)")
    args = parser.parse_args()
    if len(args.base) != len(args.new):
        parser.error(f"--base has {len(args.base)} folders and --new {len(args.new)}: give one base per new")

    base_method = args.base_method or args.method
    rows, pooled_base, pooled_new = [], {}, {}
    for base_dir, new_dir in zip(args.base, args.new, strict=True):
        base, new = eval_episodes(base_dir, base_method), eval_episodes(new_dir, args.method)
        rows.append({"base": base_dir, "new": new_dir, **paired_differences(base, new)})
        pooled_base.update({(base_dir, *k): v for k, v in base.items()})
        pooled_new.update({(base_dir, *k): v for k, v in new.items()})
    if len(rows) > 1:
        rows.append({"base": "all", "new": "all", **paired_differences(pooled_base, pooled_new)})

    keys = [k for k in PAIRED_KEYS if all(k in r for r in rows)]
    header = ["new (vs base)", "n", *(f"{k}: base / new / diff ± s.e." for k in keys)]
    cells = [
        [
            Path(r["new"]).name,
            r["n"],
            *(
                f"{r[k]['base']:.1f} / {r[k]['new']:.1f} / {r[k]['diff']:+.1f} ± {r[k]['diff_se']:.1f}"
                for k in keys
            ),
        ]
        for r in rows
    ]
    print_markdown_table(header, cells)
    if args.output:
        write_json(args.output, {"method": args.method, "base_method": base_method, "rows": rows})


if __name__ == "__main__":
    main()
