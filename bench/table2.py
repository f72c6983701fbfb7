#!/usr/bin/env python3
"""The paper's Table 2, reproduced: PPO, A2C, PILCO, MAML and a model-based reference on Task 1
(0, 80, 740) and Task 2 (22, −166, 736) mm, first on the LSTM surrogate, then on the twin.

One command (from the repository root, with a Python environment that has the `pcm` package and,
for the PPO/A2C rows, stable-baselines3 — `pip install "crates/pcm-py[baselines]"` or
`maturin develop --release` in crates/pcm-py plus `pip install stable-baselines3 matplotlib`):

    cargo build --release --bin pcm
    python bench/table2.py                 # the committed budget (≈ 40 min on 2 shared cores)
    python bench/table2.py --full          # the paper-scale budgets (hours)

Per method, per dynamics (surrogate, twin), per task: training wall time, interaction steps (on
the dynamics trained on), the final max-abs and Euclidean error x_H − x* of the deterministic
policy (SPEC §8), and a learning curve (error against wall time and against interaction steps).

- PPO, A2C: `pcm.baselines.train` (stable-baselines3 with the paper's settings), in process.
- PILCO: `pcm pilco --target X,Y,Z --dynamics D --json`; recorded as "not run" when this `pcm`
  has no `pilco` subcommand.
- MAML, the default pipeline: `pcm babble` → `pcm train-dynamics` (the surrogate, shared by every
  surrogate row) → `pcm meta-train` (defaults, on the surrogate) → `pcm adapt` (defaults), on the
  surrogate for the surrogate rows and on the twin for the twin rows (the paper's workflow:
  meta-train on the LSTM, adapt on the arm; `--maml-twin-init twin` meta-trains on the twin for
  the twin rows instead). Its row's wall time and interaction steps are the adaptation's (the
  paper's 5 min); the one-off meta-training cost is reported beside it.
- Reference: `pcm reference` — static IK through the surrogate, then Jacobian feedback on the
  plant's measured position (the surrogate itself for the surrogate rows, the twin for the twin
  rows). No learning.

Writes OUT/results.json, OUT/table.md, OUT/error_vs_wall.png, OUT/error_vs_steps.png and
OUT/logs/ (every command's output, the SB3 results, MCAP logs); the pipeline's models go to
OUT/artifacts/ (reused with --reuse).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
TASKS = {"task1": (0.0, 80.0, 740.0), "task2": (22.0, -166.0, 736.0)}
METHODS = ("ppo", "a2c", "pilco", "maml", "reference")
LABELS = {
    "ppo": "PPO",
    "a2c": "A2C (Actor–Critic)",
    "pilco": "PILCO",
    "maml": "MAML",
    "reference": "Reference (IK + feedback)",
}
# The paper's Table 2 (Task 1 only): training time (min) and max abs error (mm).
PAPER = {
    "ppo": {"minutes": 28.0, "max_abs_error_mm": 41.12},
    "a2c": {"minutes": None, "max_abs_error_mm": 23.97},
    "pilco": {"minutes": 47.0, "max_abs_error_mm": 4.6},
    "maml": {"minutes": 5.0, "max_abs_error_mm": 2.82},
    "reference": None,
}
BUDGETS = {
    # The committed run: fits ≈ 40 min on the 2 shared cores of the dev machine.
    "quick": {"sb3_timesteps": 20_000},
    # Paper-scale: the paper trained PPO for 28 min; 1 M steps is well beyond that here.
    "full": {"sb3_timesteps": 1_000_000},
}


def fmt_target(t: tuple[float, float, float]) -> str:
    return ",".join(f"{v:g}" for v in t)


class Runner:
    """Runs `pcm` subcommands, logging each command line and its output under OUT/logs."""

    def __init__(self, pcm: Path, out: Path, quiet: bool) -> None:
        self.pcm = pcm
        self.logs = out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.quiet = quiet

    def rel(self, p: Path | str) -> str:
        p = Path(p)
        try:
            return str(p.resolve().relative_to(REPO))
        except ValueError:
            return str(p)

    def command(self, args: list[str]) -> str:
        return " ".join(["pcm"] + [shlex.quote(a) for a in args])

    def run(self, name: str, args: list[str], check: bool = True) -> tuple[int, str, float]:
        """Run `pcm ARGS` (cwd = repo), write OUT/logs/NAME.log; (exit status, stdout, wall s)."""
        cmd = [str(self.pcm)] + args
        if not self.quiet:
            print(f"[table2] {self.command(args)}", flush=True)
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        with open(self.logs / f"{name}.log", "w") as f:
            f.write(f"$ {self.command(args)}\n# exit status {p.returncode}, {wall:.1f} s\n")
            f.write("## stdout\n" + p.stdout + "\n## stderr\n" + p.stderr)
        if check and p.returncode != 0:
            raise RuntimeError(f"{self.command(args)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
        return p.returncode, p.stdout, wall

    def has_subcommand(self, sub: str) -> bool:
        p = subprocess.run([str(self.pcm), sub, "--help"], cwd=REPO, capture_output=True, text=True)
        return p.returncode == 0


def row(method: str, dyn: str, task: str, **kw: Any) -> dict[str, Any]:
    r = {
        "method": method,
        "dynamics": dyn,
        "task": task,
        "target_mm": list(TASKS[task]),
        "status": "ok",
        "wall_s": None,
        "interaction_steps": None,
        "max_abs_error_mm": None,
        "euclidean_error_mm": None,
        "final_error_mm": None,
        "twin_max_abs_error_mm": None,
        "twin_euclidean_error_mm": None,
        "pretraining": None,
        "command": None,
        "curve": [],
        "note": None,
    }
    r.update(kw)
    return r


def err_stats(e: list[float]) -> tuple[float, float]:
    return max(abs(v) for v in e), math.sqrt(sum(v * v for v in e))


def eval_on_twin(act: Any, target: tuple[float, float, float], seed: int = 12345) -> list[float]:
    """One deterministic episode of `act(obs)` on the twin (the transfer of a surrogate-trained
    policy); x_H − x* (mm)."""
    import numpy as np

    import pcm

    env = pcm.ReachEnv(dynamics="twin", target=target)
    obs, info = env.reset(seed=seed)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(np.asarray(act(obs), dtype=np.float32))
        done = term or trunc
    return [float(v) for v in info["error"]]


# ----------------------------------------------------------------------------------------------
# Methods


def run_sb3(algo: str, dyn_name: str, dyn: str, task: str, steps: int, seed: int, logs: Path) -> dict[str, Any]:
    target = TASKS[task]
    call = (
        f"pcm.baselines.train({algo!r}, target={target}, dynamics={dyn!r}, "
        f"total_timesteps={steps}, seed={seed})"
    )
    try:
        from pcm import baselines

        baselines._sb3()
    except ImportError as e:
        return row(algo, dyn_name, task, status="not run", command=call, note=str(e))
    print(f"[table2] {call}", flush=True)
    r = baselines.train(algo, target=target, dynamics=dyn, total_timesteps=steps, seed=seed)
    d = r.to_dict()
    (logs / f"{algo}-{dyn_name}-{task}.json").write_text(json.dumps(d, indent=1))
    out = row(
        algo,
        dyn_name,
        task,
        wall_s=r.wall_s,
        interaction_steps=r.interaction_steps,
        max_abs_error_mm=r.max_abs_error_mm,
        euclidean_error_mm=r.euclidean_error_mm,
        final_error_mm=r.final_error_mm,
        command=call,
        curve=[dict(c) for c in d["curve"]],
        settings=d["settings"],
    )
    if dyn_name == "surrogate":
        e = eval_on_twin(lambda o: r.model.predict(o, deterministic=True)[0], target)
        out["twin_max_abs_error_mm"], out["twin_euclidean_error_mm"] = err_stats(e)
    return out


def run_pilco(run: Runner, dyn_name: str, dyn: str, task: str, have: bool) -> dict[str, Any]:
    log = run.logs / f"pilco-{dyn_name}-{task}.mcap"
    args = ["pilco", "--target", fmt_target(TASKS[task]), "--dynamics", dyn, "--json", "--log", run.rel(log)]
    cmd = run.command(args)
    if not have:
        return row("pilco", dyn_name, task, status="not run", command=cmd, note="this pcm has no `pilco` subcommand")
    code, out, _ = run.run(f"pilco-{dyn_name}-{task}", args, check=False)
    if code != 0:
        return row("pilco", dyn_name, task, status="failed", command=cmd, note=f"exit status {code}")
    s = json.loads(out)
    return row(
        "pilco",
        dyn_name,
        task,
        wall_s=s["wall_s"],
        interaction_steps=s["interaction_steps"],
        max_abs_error_mm=s["max_abs_error_mm"],
        euclidean_error_mm=s["euclidean_error_mm"],
        final_error_mm=s.get("final_error_mm"),
        command=cmd,
        curve=[
            {k: c[k] for k in ("interaction_steps", "wall_s", "max_abs_error_mm", "euclidean_error_mm")}
            for c in s.get("curve", [])
        ],
    )


def run_reference(run: Runner, dyn_name: str, plant: str, model: str, task: str) -> dict[str, Any]:
    log = run.logs / f"reference-{dyn_name}-{task}.mcap"
    args = [
        "reference",
        "--target",
        fmt_target(TASKS[task]),
        "--model",
        model,
        "--dynamics",
        plant,
        "--json",
        "--log",
        run.rel(log),
    ]
    _, out, _ = run.run(f"reference-{dyn_name}-{task}", args)
    s = json.loads(out)
    return row(
        "reference",
        dyn_name,
        task,
        wall_s=s["wall_s"],
        interaction_steps=s["interaction_steps"],
        max_abs_error_mm=s["max_abs_error_mm"],
        euclidean_error_mm=s["euclidean_error_mm"],
        final_error_mm=s["final_error_mm"],
        command=run.command(args),
        curve=s["curve"],
        note=f"model {s['model']}, {s['model_episodes']} model episodes (no plant time), "
        f"IK residual on the model {math.sqrt(sum(v * v for v in s['ik_model_error_mm'])):.3f} mm",
    )


def maml_pretrain(run: Runner, art: Path, dyn_name: str, dyn: str, seed: int, reuse: bool) -> dict[str, Any]:
    """`pcm meta-train` with the defaults on `dyn` into ART/meta-DYN (reused if there)."""
    out = art / f"meta-{dyn_name}"
    args = ["meta-train", "--dynamics", dyn, "--out", run.rel(out), "--seed", str(seed), "--quiet"]
    info_file = out / "table2-pretrain.json"
    if reuse and info_file.exists() and (out / "policy.safetensors").exists():
        return json.loads(info_file.read_text())
    _, _, wall = run.run(f"meta-train-{dyn_name}", args)
    meta = json.loads((out / "policy.json").read_text())
    cfg = meta.get("config", {})
    iters = meta.get("iteration")
    mb, traj, h = cfg.get("meta_batch"), cfg.get("trajectories"), cfg.get("env", {}).get("horizon", 10)
    steps = None
    if all(isinstance(v, int) for v in (iters, mb, traj)):
        # Pre- and post-adaptation trajectories per task per iteration.
        steps = iters * mb * traj * h * 2
    info = {"command": run.command(args), "wall_s": wall, "iterations": iters, "interaction_steps": steps}
    info_file.write_text(json.dumps(info, indent=1))
    return info


def run_maml(
    run: Runner, art: Path, dyn_name: str, dyn: str, task: str, meta_on: str, pre: dict[str, Any], seed: int
) -> dict[str, Any]:
    """Adapt the meta-policy trained on `meta_on` to `task` on `dyn` (defaults)."""
    target = TASKS[task]
    meta = art / f"meta-{meta_on}"
    save = art / f"adapted-{dyn_name}-{task}"
    log = run.logs / f"maml-adapt-{dyn_name}-{task}.mcap"
    args = [
        "adapt",
        "--init",
        run.rel(meta),
        "--target",
        fmt_target(target),
        "--dynamics",
        dyn,
        "--seed",
        str(seed),
        "--json",
        "--log",
        run.rel(log),
        "--save",
        run.rel(save),
    ]
    _, out, _ = run.run(f"maml-adapt-{dyn_name}-{task}", args)
    s = json.loads(out)
    recs = s["records"]
    cfgmeta = json.loads((save / "policy.json").read_text()).get("config", {}).get("adapt", {})
    traj = int(cfgmeta.get("trajectories", 20))
    h = 10
    updates = len(recs) - 1
    r = row(
        "maml",
        dyn_name,
        task,
        wall_s=s["wall_s"],
        interaction_steps=updates * traj * h,
        max_abs_error_mm=s["max_abs_error_mm"],
        euclidean_error_mm=s["euclidean_error_mm"],
        final_error_mm=s["final_error_mm"],
        command=run.command(args),
        pretraining=pre,
        curve=[
            {
                "interaction_steps": rec["update"] * traj * h,
                "wall_s": rec["elapsed_s"],
                "max_abs_error_mm": rec["max_abs_error_mm"],
                "euclidean_error_mm": rec["euclidean_error_mm"],
            }
            for rec in recs
        ],
        updates=updates,
        updates_to_3mm=s.get("updates_to_3mm"),
        note=f"{updates} adaptation updates × {traj} trajectories on {dyn_name}; meta-trained "
        f"beforehand on {meta_on}: {pre.get('iterations')} iterations, {pre.get('wall_s', 0):.0f} s",
    )
    if dyn_name == "surrogate":
        import pcm

        pol = pcm.Policy.load(save)
        e = eval_on_twin(pol.mean, target)
        r["twin_max_abs_error_mm"], r["twin_euclidean_error_mm"] = err_stats(e)
    return r


# ----------------------------------------------------------------------------------------------
# Output


def fmt(v: Any, nd: int = 2) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def fmt_steps(v: Any) -> str:
    return "—" if v is None else f"{int(v):,}"


def compact(res: dict[str, Any]) -> list[str]:
    """One line per method: max abs error (mm) and wall time per dynamics and task, and the
    paper's Task 1 figures."""
    cols = [(d, t) for d in ("surrogate", "twin") for t in TASKS]
    head = " | ".join(f"{d} {t.replace('task', 'Task ')}" for d, t in cols)
    lines = [
        "Max abs error (mm) / training wall time (s) / interaction steps:",
        "",
        f"| method | {head} | paper, Task 1 |",
        "|---" * (len(cols) + 2) + "|",
    ]
    for m in METHODS:
        cells = []
        for d, t in cols:
            r = next((r for r in res["rows"] if (r["method"], r["dynamics"], r["task"]) == (m, d, t)), None)
            if r is None:
                cells.append("—")
            elif r["status"] != "ok":
                cells.append(r["status"])
            else:
                cells.append(
                    f"**{fmt(r['max_abs_error_mm'])}** / {fmt(r['wall_s'], 1)} s / {fmt_steps(r['interaction_steps'])}"
                )
        p = PAPER.get(m)
        paper = "—"
        if p:
            mins = "?" if p["minutes"] is None else f"{p['minutes']:g} min"
            paper = f"{p['max_abs_error_mm']} mm / {mins}"
        lines.append(f"| {LABELS[m]} | " + " | ".join(cells) + f" | {paper} |")
    return lines


def markdown(res: dict[str, Any]) -> str:
    lines = [
        "# Table 2, reproduced",
        "",
        "Produced by " + " then ".join(f"`{c}`" for c in res["invocations"]) + f" ({res['budget']} budget: PPO/A2C "
        f"{res['sb3_timesteps']:,} steps each; the rest at their defaults) on {res['machine']}, "
        f"{res['date']}; {(res['total_wall_s'] + res.get('total_wall_s_earlier', 0.0)) / 60:.1f} min of wall time summed over the invocations.",
        "",
        "Final error of the deterministic policy's episode from rest (x_H − x*, SPEC §8). "
        "Wall time and interaction steps are those of training on the dynamics named; MAML's are "
        "the adaptation's (as the paper's 5 min), with the one-off meta-training in the notes. "
        "\"On the twin\" for the surrogate rows: the same policy run on the twin (the transfer "
        "gap).",
        "",
        "The paper's numbers (Task 1 only): PPO 28 min / 41.12 mm, Actor–Critic ? / 23.97 mm, "
        "PILCO 47 min / 4.6 mm, MAML 5 min / 2.82 mm (max abs error).",
        "",
    ]
    lines += compact(res) + [""]
    for dyn_name, title in (("surrogate", "On the LSTM surrogate"), ("twin", "On the twin")):
        lines += [f"## {title}", ""]
        for task in TASKS:
            t = TASKS[task]
            lines += [
                f"### {task.replace('task', 'Task ')} ({t[0]:g}, {t[1]:g}, {t[2]:g}) mm",
                "",
                "| method | wall (s) | interaction steps | max abs (mm) | Euclidean (mm) | on the twin: max abs (mm) | paper: time / max abs |",
                "|---|---|---|---|---|---|---|",
            ]
            for r in res["rows"]:
                if r["dynamics"] != dyn_name or r["task"] != task:
                    continue
                p = PAPER.get(r["method"]) if task == "task1" else None
                paper = "—"
                if p:
                    mins = "?" if p["minutes"] is None else f"{p['minutes']:g} min"
                    paper = f"{mins} / {p['max_abs_error_mm']} mm"
                if r["status"] != "ok":
                    lines.append(f"| {LABELS[r['method']]} | {r['status']} | | | | | {paper} |")
                    continue
                lines.append(
                    f"| {LABELS[r['method']]} | {fmt(r['wall_s'], 1)} | {fmt_steps(r['interaction_steps'])} | "
                    f"{fmt(r['max_abs_error_mm'])} | {fmt(r['euclidean_error_mm'])} | "
                    f"{fmt(r['twin_max_abs_error_mm'])} | {paper} |"
                )
            lines.append("")
    lines += ["## Notes and commands", ""]
    for r in res["rows"]:
        extra = f" — {r['note']}" if r.get("note") else ""
        lines.append(f"- {LABELS[r['method']]}, {r['dynamics']}, {r['task']}: `{r['command']}`{extra}")
    lines += [""]
    for k, v in res.get("pretraining", {}).items():
        lines.append(f"- MAML pre-training, {k}: `{v['command']}`, {v['wall_s']:.0f} s, "
                     f"{fmt_steps(v.get('interaction_steps'))} interaction steps")
    for k, v in res.get("pipeline", {}).items():
        lines.append(f"- pipeline, {k}: `{v['command']}`, {v['wall_s']:.0f} s")
    return "\n".join(lines) + "\n"


def figures(res: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"ppo": "C0", "a2c": "C1", "pilco": "C2", "maml": "C3", "reference": "C4"}
    for xkey, fname, xlabel, xfloor in (
        ("wall_s", "error_vs_wall.png", "training wall time (s; start drawn at 0.01 s)", 0.01),
        ("interaction_steps", "error_vs_steps.png", "interaction steps (start drawn at 10)", 10.0),
    ):
        fig, axes = plt.subplots(2, 2, figsize=(12, 8.5), sharey=True)
        for i, dyn_name in enumerate(("surrogate", "twin")):
            for j, task in enumerate(TASKS):
                ax = axes[i][j]
                for r in res["rows"]:
                    if r["dynamics"] != dyn_name or r["task"] != task or r["status"] != "ok":
                        continue
                    pts = [c for c in r["curve"] if c.get(xkey) is not None]
                    # Log axes: x below the floor (the start of training) is drawn at the floor,
                    # errors below 0.1 mm at 0.1 mm.
                    xs = [max(c[xkey], xfloor) for c in pts]
                    ys = [max(c["max_abs_error_mm"], 0.1) for c in pts]
                    ax.plot(xs, ys, "-o", ms=2.5, color=colors[r["method"]], label=LABELS[r["method"]])
                if task == "task1" and xkey == "wall_s":
                    for m, p in PAPER.items():
                        if p and p["minutes"]:
                            ax.plot(p["minutes"] * 60, p["max_abs_error_mm"], "*", ms=12, color=colors[m],
                                    markeredgecolor="k", label=f"paper: {LABELS[m]}")
                ax.axhline(3.0, color="0.5", lw=0.8, ls="--")
                ax.set_xscale("log")
                ax.set_yscale("log")
                ax.set_title(f"{dyn_name}, {task.replace('task', 'Task ')} {TASKS[task]}")
                ax.set_xlabel(xlabel)
                if j == 0:
                    ax.set_ylabel("final max abs error (mm; < 0.1 drawn at 0.1)")
                ax.grid(True, which="both", alpha=0.3)
                ax.legend(fontsize=7)
        fig.suptitle("Table 2 reproduced: final error of the deterministic policy during training "
                     "(dashed: 3 mm; stars: the paper's Task 1 results)")
        fig.tight_layout()
        tmp = out / (fname + ".tmp.png")
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, out / fname)
        plt.close(fig)


# ----------------------------------------------------------------------------------------------


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "table2")
    ap.add_argument("--pcm", type=Path, default=None, help="the pcm binary (default: $PCM_BIN, else target/release/pcm)")
    ap.add_argument("--full", action="store_true", help="the paper-scale budgets (hours)")
    ap.add_argument("--sb3-timesteps", type=int, default=None, help="PPO/A2C budget (overrides the budget)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of " + ",".join(METHODS))
    ap.add_argument("--dynamics", default="surrogate,twin", help="comma-separated subset of surrogate,twin")
    ap.add_argument("--tasks", default="task1,task2")
    ap.add_argument("--surrogate", type=Path, default=None, help="use this trained surrogate instead of babbling and training one")
    ap.add_argument("--reuse", action="store_true", help="reuse the pipeline's artifacts (surrogate, meta-policies) in OUT/artifacts")
    ap.add_argument(
        "--maml-twin-init",
        choices=("surrogate", "twin"),
        default="surrogate",
        help="the MAML twin rows adapt the meta-policy trained on the surrogate (the paper's workflow: "
        "meta-train on the LSTM, adapt on the arm; default) or one meta-trained on the twin",
    )
    ap.add_argument("--prepare", action="store_true", help="only run the one-off stages (babble, train-dynamics, meta-train) into OUT/artifacts, for a later --reuse run")
    ap.add_argument("--merge", action="store_true", help="keep the rows of OUT/results.json that this run does not produce (a table assembled from several runs; each row keeps its command)")
    ap.add_argument("--merge-from", type=Path, action="append", default=[], help="also keep the rows of this results.json (repeatable)")
    ap.add_argument("--artifacts", type=Path, default=None, help="the pipeline's models (default OUT/artifacts)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args()

    budget = "full" if a.full else "quick"
    sb3_steps = a.sb3_timesteps or BUDGETS[budget]["sb3_timesteps"]
    methods = [m for m in a.methods.split(",") if m]
    dyns = [d for d in a.dynamics.split(",") if d]
    tasks = [t for t in a.tasks.split(",") if t]
    for m in methods:
        if m not in METHODS:
            ap.error(f"--methods: unknown {m!r}")
    for d in dyns:
        if d not in ("surrogate", "twin"):
            ap.error(f"--dynamics: unknown {d!r}")
    for t in tasks:
        if t not in TASKS:
            ap.error(f"--tasks: unknown {t!r}")
    pcm_bin = a.pcm or Path(os.environ.get("PCM_BIN") or REPO / "target" / "release" / "pcm")
    if not pcm_bin.exists():
        ap.error(f"no pcm binary at {pcm_bin}: cargo build --release --bin pcm (or --pcm PATH)")
    out = a.out.resolve()
    art = (a.artifacts or out / "artifacts").resolve()
    art.mkdir(parents=True, exist_ok=True)
    run = Runner(pcm_bin.resolve(), out, a.quiet)
    t_start = time.perf_counter()
    res: dict[str, Any] = {
        "command": shlex.join(["python", "bench/table2.py"] + sys.argv[1:]),
        "budget": budget,
        "sb3_timesteps": sb3_steps,
        "seed": a.seed,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores ({platform.platform()})",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "pipeline": {},
        "pretraining": {},
        "rows": [],
    }
    try:
        import torch

        res["versions"] = {"torch": torch.__version__}
        import stable_baselines3

        res["versions"]["stable_baselines3"] = stable_baselines3.__version__
    except ImportError:
        pass

    # The surrogate (the paper trains every method on it): the default pipeline's first stages.
    sur = None
    if "surrogate" in dyns or (a.maml_twin_init == "surrogate" and "maml" in methods) or "reference" in methods:
        if a.surrogate:
            sur = a.surrogate
        else:
            sur = art / "surrogate"
            data = art / "babble.csv"
            info_file = art / "table2-pipeline.json"
            if a.reuse and (sur / "surrogate.json").exists() and info_file.exists():
                res["pipeline"] = json.loads(info_file.read_text())
            else:
                args = ["babble", "--out", run.rel(data), "--seed", str(a.seed)]
                _, _, w = run.run("babble", args)
                res["pipeline"]["babble"] = {"command": run.command(args), "wall_s": w}
                args = ["train-dynamics", "--data", run.rel(data), "--out", run.rel(sur), "--seed", str(a.seed)]
                _, _, w = run.run("train-dynamics", args)
                res["pipeline"]["train-dynamics"] = {"command": run.command(args), "wall_s": w}
                info_file.write_text(json.dumps(res["pipeline"], indent=1))
    dyn_arg = {"surrogate": run.rel(sur) if sur else None, "twin": "twin"}
    have_pilco = run.has_subcommand("pilco") if not a.prepare else False

    earlier = [out / "results.json"] if a.merge and (out / "results.json").exists() else []
    earlier += a.merge_from
    res["invocations"] = []
    res["total_wall_s_earlier"] = 0.0
    ran = {(m, d, t) for m in methods for d in dyns for t in tasks}
    for f in earlier:
        # Keep the rows of earlier runs for what this one does not run.
        old = json.loads(Path(f).read_text())
        seen = {(r["method"], r["dynamics"], r["task"]) for r in res["rows"]}
        res["rows"] += [
            r for r in old.get("rows", []) if (r["method"], r["dynamics"], r["task"]) not in ran | seen
        ]
        res["invocations"] += [c for c in old.get("invocations", [old.get("command")]) if c not in res["invocations"]]
        for k in ("pipeline", "pretraining"):
            res[k] = {**old.get(k, {}), **res[k]}
        res["total_wall_s_earlier"] += old.get("total_wall_s", 0.0) + old.get("total_wall_s_earlier", 0.0)
        res["sb3_timesteps"] = old.get("sb3_timesteps", res["sb3_timesteps"]) if "ppo" not in methods and "a2c" not in methods else res["sb3_timesteps"]
    res["invocations"].append(res["command"])

    def save() -> None:
        res["total_wall_s"] = time.perf_counter() - t_start
        tmp = out / "results.json.tmp"
        tmp.write_text(json.dumps(res, indent=1))
        os.replace(tmp, out / "results.json")

    def meta_dyn(dyn_name: str) -> str:
        """Where the meta-policy that adapts on `dyn_name` is trained."""
        return "twin" if dyn_name == "twin" and (a.maml_twin_init == "twin" or sur is None) else "surrogate"

    if a.prepare:
        # Only the one-off stages (surrogate, meta-training), for a later --reuse run.
        for md in sorted({meta_dyn(d) for d in dyns}):
            if "maml" in methods:
                maml_pretrain(run, art, md, dyn_arg[md], a.seed, a.reuse)
        print(f"[table2] prepared {art} in {time.perf_counter() - t_start:.0f} s")
        return 0
    for dyn_name in dyns:
        dyn = dyn_arg[dyn_name]
        if "maml" in methods:
            md = meta_dyn(dyn_name)
            if md not in res["pretraining"]:
                res["pretraining"][md] = maml_pretrain(run, art, md, dyn_arg[md], a.seed, a.reuse)
        for task in tasks:
            for m in methods:
                if m in ("ppo", "a2c"):
                    r = run_sb3(m, dyn_name, dyn, task, sb3_steps, a.seed, run.logs)
                elif m == "pilco":
                    r = run_pilco(run, dyn_name, dyn, task, have_pilco)
                elif m == "maml":
                    md = meta_dyn(dyn_name)
                    r = run_maml(run, art, dyn_name, dyn, task, md, res["pretraining"][md], a.seed)
                else:
                    model = dyn_arg["surrogate"] or "twin"
                    r = run_reference(run, dyn_name, dyn, model, task)
                res["rows"].append(r)
                print(
                    f"[table2] {dyn_name} {task} {m}: {r['status']}, max abs {fmt(r['max_abs_error_mm'])} mm, "
                    f"{fmt(r['wall_s'], 1)} s, {fmt_steps(r['interaction_steps'])} steps",
                    flush=True,
                )
                save()
    order = {m: i for i, m in enumerate(METHODS)}
    res["rows"].sort(key=lambda r: (r["dynamics"] != "surrogate", r["task"], order[r["method"]]))
    save()
    md = markdown(res)
    (out / "table.md").write_text(md)
    try:
        figures(res, out)
    except ImportError as e:
        print(f"[table2] no figures: {e} (pip install matplotlib)", file=sys.stderr)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
