"""The ablation of the paper's Table II: each training variant on AP_mu and on lift success.

For every config in ``tasks/train/ablation/`` (grasp-only, + NCD, + NCD + L_reg, + NCD + one
regularizer): train it (resumable; skipped when its ``model.pt`` exists), then

* AP_mu, AP_0.8, AP_0.4 on the task's scenes, per object split (seen / novel), with the
  paper's k = 5 x objects (``ncd_bench.evaluation.evaluate_ap_task``);
* the real-robot protocol (``ncd_bench.runner.run_benchmark``): success rate and attempts with a
  collision.

The grasp-only variant is ranked by ``s_grasp`` (``grasp-only@weights``), every other one by
``s_grasp x f`` (``ncd@weights``). Results: ``OUT/ablation.json`` and ``OUT/ablation.md``.

Usage::

    .venv/bin/python bench/ablation.py [--out out/ablation] [--scenes 20] [--workers 2]
        [--variants grasp_only ncd ncd_reg ncd_ffc ncd_sym ncd_sa] [--min-score 0]
"""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path

from ncd_bench.evaluation import evaluate_ap_task
from ncd_bench.models.policy import LearnedPolicy
from ncd_bench.models.train import load_train_config, train
from ncd_bench.policies import register_policy
from ncd_bench.runner import run_benchmark

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "tasks" / "train" / "ablation"
ROWS = {
    "grasp_only": "grasp-only (detector alone)",
    "ncd": "+ NCD",
    "ncd_reg": "+ NCD + L_reg",
    "ncd_ffc": "+ NCD + L_ffc",
    "ncd_sym": "+ NCD + L_sym",
    "ncd_sa": "+ NCD + L_sa",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "ablation")
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--scenes", type=int, default=None, help="override protocol.scenes")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=list(ROWS))
    parser.add_argument(
        "--min-score",
        type=float,
        default=None,
        help="the learned policies' score threshold (LearnedPolicy.min_score; default: theirs). "
        "Set, the policies are built in this process and the protocol runs with one worker; "
        "0 repeats the rows measured before the threshold existed",
    )
    args = parser.parse_args()
    # Rows of earlier runs stay (a run of some variants adds to the table, it does not reset it).
    table_path = args.out / "ablation.json"
    table = json.loads(table_path.read_text()) if table_path.is_file() else {}
    for name in args.variants:
        cfg, base = load_train_config(CONFIGS / f"{name}.yaml")
        weights = base / cfg.out / "model.pt"
        if not weights.is_file():
            weights = train(cfg, base, resume=True)
        base_name = "grasp-only" if name == "grasp_only" else "ncd"
        policy = f"{base_name}@{weights}"
        workers = args.workers
        if args.min_score is not None:
            policy = f"{policy}?min_score={args.min_score:g}"
            register_policy(policy)(
                partial(
                    LearnedPolicy,
                    name=policy,
                    use_ncd=base_name == "ncd",
                    weights=weights,
                    min_score=args.min_score,
                )
            )
            workers = 1  # the registration lives in this process only
        ap = evaluate_ap_task(args.task, [policy], args.out / name / "ap", scenes=args.scenes)
        bench = run_benchmark(
            args.task,
            [policy],
            args.out / name / "bench",
            workers=workers,
            resume=True,
            scenes=args.scenes,
        )
        table[name] = {
            "ap": ap["policies"][policy]["paper"],
            "bench": bench["policies"][policy],
            "min_score": LearnedPolicy.min_score if args.min_score is None else args.min_score,
        }
        table_path.write_text(json.dumps(table, indent=2))
    lines = [
        "| variant | AP all | AP seen | AP_0.8 seen | AP_0.4 seen | AP novel | success "
        "| attempts with collision | min_score |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in [n for n in ROWS if n in table]:
        ap, b = table[name]["ap"], table[name]["bench"]

        def pct(split: str, key: str, ap=ap) -> str:
            return f"{100 * ap[split][key]:.1f}" if split in ap else "-"

        lines.append(
            f"| {ROWS[name]} | {pct('all', 'ap')} | {pct('seen', 'ap')} | {pct('seen', 'ap_0.8')} | "
            f"{pct('seen', 'ap_0.4')} | {pct('novel', 'ap')} | "
            f"{100 * b['success_rate']:.1f}% | {100 * b['collision_attempt_rate']:.1f}% | "
            f"{table[name].get('min_score', 0):g} |"
        )
    (args.out / "ablation.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
