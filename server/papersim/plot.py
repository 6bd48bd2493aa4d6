"""Fig. 4-style PNG of papersim traces: y_f and y_l - y_f over time, one column per F1."""

from __future__ import annotations

from pathlib import Path

from server.papersim.sim import RunTrace

COLOURS = {"spbt": "#1f77b4", "frbt": "#d62728", "igbt": "#2ca02c"}


def plot_traces(traces: list[RunTrace], path: str | Path, contact_time_s: float, title: str = "") -> Path:
    """Write the figure to ``path`` (PNG) and return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = sorted({tr.f1_hz for tr in traces}, reverse=True)
    fig, axes = plt.subplots(2, len(rates), figsize=(5.2 * len(rates), 6.4), sharex=True, squeeze=False)
    for col, rate in enumerate(rates):
        top, bottom = axes[0, col], axes[1, col]
        for tr in (t for t in traces if t.f1_hz == rate):
            colour = COLOURS.get(tr.method.value)
            label = tr.method.value.upper()
            top.plot(tr.t_s, tr.y_f_rad, color=colour, label=label, lw=1.2)
            bottom.plot(tr.t_s, (tr.y_l_rad - tr.y_f_rad) * 1e3, color=colour, label=label, lw=1.2)
        for ax in (top, bottom):
            ax.axvline(contact_time_s, color="0.6", ls="--", lw=0.8)
            ax.grid(True, alpha=0.3)
        top.set_title(f"F1 = {rate:g} Hz")
        top.set_ylabel("follower position $y_f$ [rad]")
        bottom.set_ylabel("position error $y_l - y_f$ [mrad]")
        bottom.set_xlabel("time [s]")
        top.legend(loc="upper left")
        errors = [(tr.y_l_rad - tr.y_f_rad) * 1e3 for tr in traces if tr.f1_hz == rate]
        finite = [e[abs(e) < 1e6] for e in errors]
        lo = min(float(e.min()) for e in finite if e.size)
        hi = max(float(e.max()) for e in finite if e.size)
        pad = 0.05 * (hi - lo + 1e-9)
        bottom.set_ylim(lo - pad, hi + pad)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_stability_map(result, derivative_on: str, path: str | Path) -> Path:
    """Stability map of one discretisation (a :class:`server.papersim.stability.StabilityMap`): a grid
    of law x rate rows and delay columns, green = stable, red = not, with the contact-force error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from server.papersim.sim import MAP_LAWS as LABELS

    delays = result.config.delays_ms
    rates = result.config.rates_hz
    rows = [(law, f) for law in LABELS for f in rates]
    grid = np.zeros((len(rows), len(delays)))
    fig, ax = plt.subplots(figsize=(1.0 + 0.95 * len(delays), 0.9 + 0.42 * len(rows)))
    for i, (law, f) in enumerate(rows):
        for j, d in enumerate(delays):
            c = result.cell(law, derivative_on, f, d)
            grid[i, j] = 1.0 if c.stable else 0.0
            text = ("✓" if c.stable else c.status) + ("" if c.force_error is None else f"\n{c.force_error:.2f}")
            ax.text(j, i, text, ha="center", va="center", fontsize=7)
    ax.imshow(grid, cmap=matplotlib.colors.ListedColormap(["#f4a6a6", "#a8dba8"]), vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(delays)), [f"{d:g}" for d in delays])
    names = {"igbt-da": "IGBT d-a"}
    ax.set_yticks(range(len(rows)), [f"{names.get(law, law.upper())} {f:g} Hz" for law, f in rows])
    ax.set_xlabel("one-way delay [ms]")
    for k in range(1, len(LABELS)):
        ax.axhline(k * len(rates) - 0.5, color="k", lw=0.8)
    ax.set_title(f"contact stability, derivative on the {derivative_on} (cell: status, force error / f_l)", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_delay_traces(traces: list[RunTrace], path: str | Path, params, title: str = "") -> Path:
    """Plain vs delay-aware runs (same law, rate and delay): felt force and position error over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8.0, 6.0), sharex=True)
    for tr in traces:
        shaped = tr.spec is not None and tr.spec.shaping is not None
        label = "delay-aware IGBT" if shaped else "plain IGBT"
        colour = "#2ca02c" if shaped else "#d62728"
        wall = params.k_env_n_m_per_rad * np.maximum(tr.y_f_rad - tr.y_env_rad, 0.0)
        wall[tr.t_s < params.contact_time_s] = 0.0
        top.plot(tr.t_s, -tr.u_l / params.force_n_m, color=colour, lw=0.9, label=f"{label}: felt force")
        top.plot(tr.t_s, wall / params.force_n_m, color=colour, lw=0.9, ls=":", label=f"{label}: wall force")
        bottom.plot(tr.t_s, (tr.y_l_rad - tr.y_f_rad) * 1e3, color=colour, lw=0.9, label=label)
    top.set_ylabel("force / f_l")
    top.set_ylim(-2.0, 6.0)
    bottom.set_ylabel("y_l - y_f [mrad]")
    bottom.set_ylim(-20.0, 40.0)
    bottom.set_xlabel("time [s]")
    for ax in (top, bottom):
        ax.axvline(params.contact_time_s, color="0.6", ls="--", lw=0.8)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
