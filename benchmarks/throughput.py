"""
Env steps per second of NAF vs SB3's DDPG and TD3 on Reacher-v5, interleaved in one run.

Same work for all: ``net_arch=[256, 256]`` (TD3/DDPG: actor and critic), batch 256, one gradient step per env
step (``train_freq=1, gradient_steps=1``), Gaussian noise 0.1, one torch thread (unless ``--threads``).
The algorithms are timed in alternating chunks (rotating order) so that machine noise hits all of them alike;
the headline is the ratio of their total times.

``--components`` also times the parts NAF replaces (Adam step, Polyak update) against the SB3
versions, which are the figures cited in the code comments.

    python benchmarks/throughput.py                       # CPU, writes benchmarks/results/throughput_cpu.*
    python benchmarks/throughput.py --device cuda         # GPU figures, throughput_cuda.*
"""

import argparse
import csv
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DDPG, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS_DIR, markdown_table, meta_markdown, metadata, write_json

from sb3_naf import NAF

ALGOS: dict[str, type[BaseAlgorithm]] = {"naf": NAF, "ddpg": DDPG, "td3": TD3}


def make_model(name: str, env_id: str, device: str, warmup: int, seed: int) -> BaseAlgorithm:
    env = gym.make(env_id)
    n_actions = env.action_space.shape[0]  # type: ignore[index]
    return ALGOS[name](
        "MlpPolicy",
        env,
        learning_starts=warmup,
        batch_size=256,
        train_freq=1,
        gradient_steps=1,
        action_noise=NormalActionNoise(np.zeros(n_actions), 0.1 * np.ones(n_actions)),
        policy_kwargs={"net_arch": [256, 256]},
        seed=seed,
        device=device,
    )


def time_call(fn: Callable[[], Any], repeats: int) -> float:
    """Median milliseconds of ``fn()`` over ``repeats`` calls after a warm-up."""
    for _ in range(10):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def components(model: NAF, repeats: int = 300) -> list[dict[str, Any]]:
    """Time NAF's replacements against the SB3 parts they replace, on the trained model's own data."""
    from stable_baselines3.common.utils import polyak_update

    from sb3_naf.common.utils import polyak_update_

    params, target = list(model.naf_net.parameters()), list(model.naf_net_target.parameters())
    rows = [
        ("Polyak update", lambda: polyak_update(params, target, 0.005), lambda: polyak_update_(params, target, 0.005)),
    ]
    for p in params:
        p.grad = th.randn_like(p)
    results = []
    for label, sb3_fn, naf_fn in rows:
        sb3_ms, naf_ms = time_call(sb3_fn, repeats), time_call(naf_fn, repeats)
        results.append({"component": label, "sb3_ms": sb3_ms, "sb3_naf_ms": naf_ms, "speedup": sb3_ms / naf_ms})
    for label, kwargs in (("Adam step (fused vs per-tensor loop)", {"fused": True}),):
        plain = th.optim.Adam(params, lr=1e-5)
        fused = th.optim.Adam(params, lr=1e-5, **kwargs)
        sb3_ms, naf_ms = time_call(plain.step, repeats), time_call(fused.step, repeats)
        results.append({"component": label, "sb3_ms": sb3_ms, "sb3_naf_ms": naf_ms, "speedup": sb3_ms / naf_ms})
    return results


GEMM_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::matmul")


def gemm_profile(model: BaseAlgorithm, steps: int) -> dict[str, float]:
    """
    Per env step: wall time under the torch profiler, time inside matrix products (GEMMs) and their count.

    Shows how much of a step is the network arithmetic itself, which no overhead removal can take away.
    """
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        start = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        wall = time.perf_counter() - start
    gemm_us, gemm_calls, total_us = 0.0, 0, 0.0
    for event in prof.key_averages():
        total_us += event.self_cpu_time_total
        if event.key in GEMM_OPS:
            gemm_us += event.self_cpu_time_total
            gemm_calls += event.count
    return {
        "ms_per_step_profiled": 1e3 * wall / steps,
        "torch_ops_ms_per_step": total_us / 1e3 / steps,
        "gemm_ms_per_step": gemm_us / 1e3 / steps,
        "gemm_calls_per_step": gemm_calls / steps,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Reacher-v5")
    parser.add_argument("--algos", nargs="+", default=["naf", "ddpg", "td3"], choices=sorted(ALGOS))
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--warmup", type=int, default=1000, help="random steps before training starts (not timed)")
    parser.add_argument("--chunk", type=int, default=500, help="env steps per timed chunk")
    parser.add_argument("--rounds", type=int, default=6, help="chunks per algorithm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--components", action="store_true", help="also time the replaced components")
    parser.add_argument("--profile", action="store_true", help="also profile where each step's time goes (GEMM share)")
    parser.add_argument("--out", default=RESULTS_DIR)
    args = parser.parse_args()

    if args.device.startswith("cuda") and not th.cuda.is_available():
        parser.error("--device cuda but no GPU is available")
    th.set_num_threads(args.threads)
    meta = metadata(args.device)
    models = {name: make_model(name, args.env, args.device, args.warmup, args.seed) for name in args.algos}
    for model in models.values():
        # Fill the buffer past `learning_starts` and run a few updates (allocations, lazy init), untimed.
        model.learn(args.warmup + 200)

    seconds = dict.fromkeys(models, 0.0)
    chunks: list[dict[str, Any]] = []
    names = list(models)
    for round_idx in range(args.rounds):
        order = names[round_idx % len(names) :] + names[: round_idx % len(names)]
        for name in order:
            start = time.perf_counter()
            models[name].learn(args.chunk, reset_num_timesteps=False)
            elapsed = time.perf_counter() - start
            seconds[name] += elapsed
            chunks.append({"round": round_idx, "algo": name, "steps": args.chunk, "seconds": elapsed})
            print(f"round {round_idx} {name:5s} {args.chunk / elapsed:7.1f} steps/s", flush=True)

    total_steps = args.chunk * args.rounds
    summary = {
        name: {
            "steps_per_second": total_steps / seconds[name],
            "median_chunk_steps_per_second": float(
                np.median([c["steps"] / c["seconds"] for c in chunks if c["algo"] == name])
            ),
        }
        for name in models
    }
    ratios = {f"naf/{name}": seconds[name] / seconds["naf"] for name in models if name != "naf" and "naf" in models}
    result = {"meta": meta, "settings": vars(args), "summary": summary, "ratios": ratios, "chunks": chunks}
    if args.components and "naf" in models:
        result["components"] = components(models["naf"])  # type: ignore[arg-type]

    if args.profile:
        result["profile"] = {name: gemm_profile(model, 300) for name, model in models.items()}

    tag = f"throughput_{args.device.split(':')[0]}"
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, f"{tag}.json"), result)
    with open(os.path.join(args.out, f"{tag}.csv"), "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=["round", "algo", "steps", "seconds"])
        writer.writeheader()
        writer.writerows(chunks)

    rows = [[name, f"{summary[name]['steps_per_second']:.1f}", f"{seconds[name] / seconds['naf']:.2f}x"] for name in models]
    table = markdown_table(["algorithm", "env steps/s", "NAF speed-up"], rows)
    parts = [f"# Throughput on {args.env} ({args.device})", "", meta_markdown(meta), "", table]
    if "components" in result:
        comp_rows = [
            [c["component"], f"{c['sb3_ms']:.3f}", f"{c['sb3_naf_ms']:.3f}", f"{c['speedup']:.1f}x"]
            for c in result["components"]
        ]
        parts += [
            "",
            "Components (median ms per call):",
            "",
            markdown_table(["component", "SB3", "sb3_naf", "speed-up"], comp_rows),
        ]
    if "profile" in result:
        prof_rows = [
            [
                name,
                f"{p['ms_per_step_profiled']:.2f}",
                f"{p['gemm_ms_per_step']:.2f}",
                f"{100 * p['gemm_ms_per_step'] / p['ms_per_step_profiled']:.0f}%",
                f"{p['gemm_calls_per_step']:.0f}",
            ]
            for name, p in result["profile"].items()
        ]
        parts += [
            "",
            "Where a step's time goes (torch profiler, 300 steps each):",
            "",
            markdown_table(["algorithm", "ms / step (profiled)", "GEMM ms / step", "GEMM share", "GEMMs / step"], prof_rows),
        ]
    markdown = "\n".join(parts) + "\n"
    with open(os.path.join(args.out, f"{tag}.md"), "w") as file:
        file.write(markdown)
    print(markdown)

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no plot (pip install -e '.[plots]')")
        return
    fig, ax = plt.subplots(figsize=(5, 3.2))
    values = [summary[name]["steps_per_second"] for name in models]
    bars = ax.bar([name.upper() for name in models], values, color=["C0", "C1", "C2", "C3"][: len(models)])
    ax.bar_label(bars, labels=[f"{v:.0f}" for v in values])
    ax.set_ylabel("env steps / s (1 gradient step each)")
    ax.set_title(f"{args.env}, {args.device}, {args.threads} thread(s), net [256, 256], batch 256", fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, f"{tag}.png"), dpi=120)


if __name__ == "__main__":
    main()
