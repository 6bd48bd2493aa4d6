"""Fig. 6-style PNG of one actuator-module run: positions (top) and currents (bottom) of both arms."""

from __future__ import annotations

from pathlib import Path

from server.experiments.pair import PairResult

LEADER, FOLLOWER = "#1f77b4", "#d62728"


def _draw(top, bottom, r: PairResult, *, legend: bool = True) -> None:
    s = r.series
    top.plot(s.t_s, s.q_leader_rad, color=LEADER, lw=1.2, label="leader")
    top.plot(s.t_s, s.q_follower_rad, color=FOLLOWER, lw=1.2, label="follower")
    top.axhline(r.obstacle_rad, color="0.3", ls="--", lw=0.9, label="obstacle")
    bottom.plot(s.t_s, s.i_leader_a, color=LEADER, lw=1.0, label="leader")
    bottom.plot(s.t_s, s.i_follower_a, color=FOLLOWER, lw=1.0, label="follower")
    bottom.axhline(0.0, color="0.6", lw=0.6)
    spans = _held_spans(s.t_s, s.held)
    for ax in (top, bottom):
        for k, (a, b) in enumerate(spans):
            ax.axvspan(
                a, b, color="#f2b134", alpha=0.25, lw=0, label="an agent held" if (k == 0 and ax is top) else None
            )
        ax.axvline(0.0, color="0.6", ls=":", lw=0.8)
        if r.time_to_contact_s is not None:
            ax.axvline(r.time_to_contact_s, color="0.45", ls="-.", lw=0.8)
        ax.grid(True, alpha=0.3)
    rate = f"{r.rate_hz:.0f}" if r.rate_hz is not None else "n/a"
    top.set_title(f"{r.mode.upper()} at {r.target_rate_hz:g} Hz (achieved {rate} Hz)", fontsize=10)
    top.set_ylabel("position [rad]")
    bottom.set_ylabel("current [A]")
    bottom.set_xlabel("time from the push [s]")
    if legend:
        top.legend(loc="lower right", fontsize=8)
        bottom.legend(loc="lower right", fontsize=8)


def _held_spans(t: list[float], held: list[int]) -> list[tuple[float, float]]:
    """Contiguous time spans where ``held`` is 1 (deadman, stale commands, mode switch)."""
    spans, start = [], None
    for k, h in enumerate(held or []):
        if h and start is None:
            start = t[k]
        elif not h and start is not None:
            spans.append((start, t[k]))
            start = None
    if start is not None:
        spans.append((start, t[-1]))
    return spans


def _save(fig, path: str | Path) -> Path:
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return out


def _figure(n_cols: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(2, n_cols, figsize=(4.2 * n_cols + 1.0, 5.6), sharex="col", squeeze=False)


def plot_pair(result: PairResult, path: str | Path) -> Path:
    """One run: the paper's Fig. 6 (a)/(e)-style pair of panels."""
    fig, axes = _figure(1)
    _draw(axes[0, 0], axes[1, 0], result)
    return _save(fig, path)


def plot_grid(results: list[PairResult], path: str | Path) -> Path:
    """Several runs side by side, like the paper's Fig. 6 (a)-(h); shared current axis."""
    fig, axes = _figure(len(results))
    for k, r in enumerate(results):
        _draw(axes[0, k], axes[1, k], r, legend=(k == 0))
    lo = min(min(min(r.series.i_leader_a), min(r.series.i_follower_a)) for r in results)
    hi = max(max(max(r.series.i_leader_a), max(r.series.i_follower_a)) for r in results)
    pad = 0.05 * (hi - lo + 1e-9)
    for k in range(len(results)):
        axes[1, k].set_ylim(lo - pad, hi + pad)
    return _save(fig, path)
