"""Figures of a run: learning curves, the confidence-vs-success scatter (paper Fig. 3), trajectory
projections with the elected expert (Appendix I), the SFT loss curve, and several runs' curves side by side
(``compare_runs``: T²VLA beside the oracle).

Figures are ``matplotlib.figure.Figure`` objects written straight to files: pyplot and its backend are
never touched, so importing this module leaves a notebook's inline plots (or any chosen backend) alone."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def subplots(nrows: int = 1, ncols: int = 1, *, figsize=None, **kwargs):
    """``(fig, axes)`` like ``pyplot.subplots``, for a figure that is only saved (``fig.savefig``)."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def learning_curves(rows: list[dict], evals: list[dict], path: str) -> str:
    """rows: per-epoch metrics (``epoch`` + scalars); evals: {epoch, success, ci95[, sampled, sampled_ci95]}
    from periodic evaluation (greedy, and the sampling policy where it was evaluated), with their CIs."""
    ep = np.asarray([r["epoch"] for r in rows])
    panels = [("train_success", "train-rollout success (monitoring)"), ("reward", "reward (after KL)"),
              ("confidence", "confidence c"), ("kl", "KL to SFT (per token)"), ("entropy", "entropy (per token)"),
              ("clip_frac", "clip fraction"), ("active_groups", "groups with a reward spread"),
              ("w", "fusion weight w"), ("length", "effective horizon (steps)"), ("grad_norm", "gradient norm")]
    fig, axes = subplots(3, 5, figsize=(20, 9.5))
    axes = axes.ravel()
    ax = axes[0]
    for key, ci, label, colour in (("success", "ci95", "greedy", "C3"), ("sampled", "sampled_ci95", "sampled", "C0")):
        pts = [e for e in evals if e.get(key) is not None]
        if not pts:
            continue
        x = [e["epoch"] for e in pts]
        ax.plot(x, [100 * e[key] for e in pts], "o-", color=colour, label=label)
        if all(e.get(ci) for e in pts):
            ax.fill_between(x, [100 * e[ci][0] for e in pts], [100 * e[ci][1] for e in pts], color=colour, alpha=0.15)
    if evals:
        ax.legend(fontsize=8)
    ax.set_title("eval success (%, 95% CI)")
    ax.set_xlabel("epoch")
    for ax, (key, title) in zip(axes[1:], panels):
        if rows and key in rows[0]:
            ax.plot(ep, [r[key] for r in rows], ".-", lw=1.2)  # markers: a one-epoch run still shows its point
        ax.set_title(title)
        ax.set_xlabel("epoch")
    ax = axes[len(panels) + 1]
    if rows:
        ax.plot(ep, [r["kl_coef"] for r in rows], ".-")
    ax.set_title("KL coefficient beta")
    ax = axes[len(panels) + 2]
    for key, label in (("conf_success_r", "pooled"), ("conf_success_r_within", "within group"),
                       ("advantage_success_r_within", "advantage, within group")):
        if rows and key in rows[0]:
            ax.plot(ep, [r[key] for r in rows], ".-", lw=1.2, label=label)
            ax.legend(fontsize=8)
    ax.axhline(0, color="gray", lw=0.6)
    ax.set_title("r(confidence or advantage, success) (monitoring)")
    for ax in axes[len(panels) + 3:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def pearson_r(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 2 or x.std() == 0 or y.std() == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def confidence_scatter(conf, success, path: str, title: str = "") -> float:
    """Confidence vs success (jittered) with the success rate per confidence decile; returns r."""
    conf, success = np.asarray(conf, float), np.asarray(success, bool)
    r = pearson_r(conf, success)
    fig, ax = subplots(figsize=(6, 4))
    jitter = np.random.default_rng(0).uniform(-0.06, 0.06, conf.shape)
    ax.scatter(conf, success + jitter, s=6, alpha=0.35, c=np.where(success, "C2", "C3"))
    if conf.size >= 10:
        edges = np.quantile(conf, np.linspace(0, 1, 11))
        idx = np.clip(np.searchsorted(edges, conf, side="right") - 1, 0, 9)
        centres = [conf[idx == b].mean() for b in range(10) if np.any(idx == b)]
        rates = [success[idx == b].mean() for b in range(10) if np.any(idx == b)]
        ax.plot(centres, rates, "k.-", label="success rate per decile")
        ax.legend(loc="center right")
    ax.set_xlabel("confidence c (mean log-prob)")
    ax.set_ylabel("success")
    ax.set_title(f"{title} r = {r:.2f} (n = {conf.size})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return r


def trajectory_projection(actions, lengths, task_ids, success, expert_index, expert_present, path: str,
                          max_tasks: int = 4) -> str:
    """Each task's rollouts of one epoch projected onto the first principal axis of their actions over
    time (Appendix I style); the elected local expert is drawn thick, successes green, failures red."""
    actions, lengths, task_ids = np.asarray(actions), np.asarray(lengths), np.asarray(task_ids)
    tasks = [t for t in np.unique(task_ids) if expert_present[t]][:max_tasks]
    fig, axes = subplots(1, max(len(tasks), 1), figsize=(4.5 * max(len(tasks), 1), 3.4), squeeze=False)
    for ax, t in zip(axes[0], tasks):
        members = np.flatnonzero(task_ids == t)
        pts = np.concatenate([actions[i, :lengths[i]] for i in members])
        mean = pts.mean(0)
        _, _, vt = np.linalg.svd(pts - mean, full_matrices=False)
        axis = vt[0]
        for i in members:
            proj = (actions[i, :lengths[i]] - mean) @ axis
            is_exp = i == expert_index[t]
            ax.plot(np.cumsum(proj), color="C2" if success[i] else "C3", lw=3 if is_exp else 0.8,
                    alpha=1.0 if is_exp else 0.5, label="elected expert" if is_exp else None)
        ax.set_title(f"task {t}")
        ax.set_xlabel("step")
        ax.set_ylabel("cumulative action on PC1")
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def loss_curve(losses, path: str, title: str = "SFT loss") -> str:
    losses = np.asarray(losses)
    fig, ax = subplots(figsize=(6, 3.5))
    ax.plot(losses, lw=0.5, alpha=0.4)
    if losses.size >= 20:
        k = max(losses.size // 50, 1)
        smooth = np.convolve(losses, np.ones(k) / k, mode="valid")
        ax.plot(np.arange(k - 1, losses.size), smooth, lw=1.5)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def compare_runs(runs: dict[str, tuple[list[dict], list[dict]]], path: str, window: int = 10) -> str:
    """Runs side by side: ``runs`` maps a label to (per-epoch rows, evals), as ``learning_curves`` takes.
    Eval success carries its 95% CI when the evals have ``ci95``; noisy per-epoch series are shown raw
    (thin) and as a ``window``-epoch running mean (thick)."""
    panels = [("train_success", "train-rollout success (T = sampling)"), ("reward", "proxy reward"),
              ("confidence", "confidence c"), ("kl", "KL to SFT (per token)")]
    fig, axes = subplots(1, 1 + len(panels), figsize=(4 * (1 + len(panels)), 3.6))
    for i, (label, (rows, evals)) in enumerate(runs.items()):
        colour = f"C{i}"
        ax = axes[0]
        if evals:
            ep = [e["epoch"] for e in evals]
            ax.plot(ep, [100 * e["success"] for e in evals], "o-", color=colour, label=label)
            if all("ci95" in e for e in evals):
                ax.fill_between(ep, [100 * e["ci95"][0] for e in evals], [100 * e["ci95"][1] for e in evals],
                                color=colour, alpha=0.15)
        ep = np.asarray([r["epoch"] for r in rows])
        for ax, (key, _) in zip(axes[1:], panels):
            if not rows or key not in rows[0]:
                continue
            y = np.asarray([r[key] for r in rows], float)
            ax.plot(ep, y, color=colour, lw=0.5, alpha=0.4)
            if y.size >= window:
                ax.plot(ep[window - 1:], np.convolve(y, np.ones(window) / window, "valid"), color=colour, lw=2,
                        label=label)
    axes[0].set_title("eval success (%), 95% CI")
    axes[0].legend()
    for ax, (_, title) in zip(axes[1:], panels):
        ax.set_title(title)
    for ax in axes:
        ax.set_xlabel("epoch")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path
