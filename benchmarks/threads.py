"""
NAF's training speed against torch's intra-op thread count, on an idle host and beside a busy process.

Each measurement is a fresh subprocess: NAF's defaults (5 gradient steps per env step, batch 256, three towers of 200 x 200),
``--steps`` env steps after ``learning_starts``, timed on the training part only. The thread counts are timed in
alternating order, ``--repeats`` times each; ``--load`` adds the same measurements with one busy-looping process
per core beside them (what a shared machine, or a second run on the same laptop, looks like to torch).
The headline is the ratio of the median times (threads = n against threads = 1).

    python benchmarks/threads.py                   # writes benchmarks/results/threads.*
"""

import argparse
import csv
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, markdown_table, meta_markdown, metadata, write_json

CHILD = r"""
import json, sys, time
import torch as th
threads = int(sys.argv[1]); env_id = sys.argv[2]; steps = int(sys.argv[3])
if threads > 0:
    th.set_num_threads(threads)
from sb3_naf import NAF
model = NAF("MlpPolicy", env_id, learning_starts=200, seed=0)
model.learn(200)  # fills learning_starts; no gradient step yet
start = time.perf_counter()
model.learn(steps, reset_num_timesteps=False)
print(json.dumps({"seconds": time.perf_counter() - start, "threads": th.get_num_threads()}))
"""


def busy() -> None:
    while True:
        pass


def measure(threads: int, env_id: str, steps: int) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(threads), env_id, str(steps)], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def plot(summary: list[dict], path: str) -> None:
    """Bars of ms per env step for each host condition, env and thread count (log scale: the loaded bars are 10x)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"{row['condition']}\n{row['env']}" for row in summary if not row["default"]]
    one = [row["ms_per_env_step"] for row in summary if not row["default"]]
    default = [row["ms_per_env_step"] for row in summary if row["default"]]
    threads = next((row["threads"] for row in summary if row["default"]), "default")
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.bar(x - 0.2, one, 0.4, label="torch.set_num_threads(1)")
    if len(default) == len(one):
        ax.bar(x + 0.2, default, 0.4, label=f"torch default ({threads} threads)")
    ax.set_xticks(x, labels)
    ax.set_yscale("log")
    ax.set_ylabel("ms per env step (5 gradient steps)")
    ax.set_title("NAF's training speed against torch's threads")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1", "Reacher-v5"])
    parser.add_argument("--steps", type=int, default=100, help="env steps timed (5 gradient steps each)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 0], help="0: torch's default")
    parser.add_argument("--load", action="store_true", help="also time beside one busy process per core")
    parser.add_argument("--tag", default="threads")
    parser.add_argument("--plot-only", action="store_true", help="redraw the PNG from <tag>.json without measuring")
    args = parser.parse_args()
    if args.plot_only:
        with open(os.path.join(RESULTS_DIR, f"{args.tag}.json")) as file:
            plot(json.load(file)["summary"], os.path.join(RESULTS_DIR, f"{args.tag}.png"))
        return

    conditions = ["idle"] + (["loaded"] if args.load else [])
    rows = []
    for condition in conditions:
        workers = []
        if condition == "loaded":
            workers = [mp.Process(target=busy, daemon=True) for _ in range(os.cpu_count() or 1)]
            for worker in workers:
                worker.start()
            time.sleep(1.0)
        try:
            for env_id in args.envs:
                for repeat in range(args.repeats):
                    order = args.threads if repeat % 2 == 0 else list(reversed(args.threads))
                    for threads in order:
                        result = measure(threads, env_id, args.steps)
                        rows.append(
                            {
                                "condition": condition,
                                "env": env_id,
                                "requested": threads,
                                "threads": result["threads"],
                                "repeat": repeat,
                                "seconds": result["seconds"],
                            }
                        )
                        print(rows[-1], flush=True)
        finally:
            for worker in workers:
                worker.terminate()

    os.makedirs(RESULTS_DIR, exist_ok=True)
    with open(os.path.join(RESULTS_DIR, f"{args.tag}.csv"), "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)

    table = []
    summary = []
    for condition in conditions:
        for env_id in args.envs:
            medians = {}
            for threads in args.threads:
                times = [
                    r["seconds"]
                    for r in rows
                    if r["condition"] == condition and r["env"] == env_id and r["requested"] == threads
                ]
                used = next(r["threads"] for r in rows if r["env"] == env_id and r["requested"] == threads)
                medians[threads] = (float(np.median(times)), used)
            base = medians[args.threads[0]][0]
            for threads, (median, used) in medians.items():
                label = f"{used} (torch default)" if threads == 0 else str(used)
                ms = 1000 * median / args.steps
                table.append([condition, env_id, label, f"{ms:.0f}", f"{median / base:.2f}x"])
                summary.append(
                    {
                        "condition": condition,
                        "env": env_id,
                        "threads": used,
                        "default": threads == 0,
                        "ms_per_env_step": ms,
                        "ratio_to_first": median / base,
                    }
                )
    meta = metadata()
    write_json(os.path.join(RESULTS_DIR, f"{args.tag}.json"), {"meta": meta, "args": vars(args), "summary": summary})
    header = ["host", "env", "torch threads", "ms per env step (5 gradient steps)", f"time / {args.threads[0]} thread"]
    text = (
        f"# NAF's training speed against torch's thread count\n\n"
        f"Median of {args.repeats} fresh processes, {args.steps} env steps each after `learning_starts`, NAF's defaults "
        "(5 gradient steps per env step, batch 256, three towers of 200 x 200). "
        '"loaded": one busy-looping process per core beside the run.\n\n'
        + markdown_table(header, table)
        + "\n\n"
        + meta_markdown(meta)
        + "\n"
    )
    plot(summary, os.path.join(RESULTS_DIR, f"{args.tag}.png"))
    with open(os.path.join(RESULTS_DIR, f"{args.tag}.md"), "w") as file:
        file.write(text)
    print(text)


if __name__ == "__main__":
    main()
