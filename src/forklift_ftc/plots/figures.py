"""Figures equivalent to the paper's Figs 4-9.

* :func:`plot_reconstruction` (Figs 4-6): for each monitored sensor, the faulty measurement
  against the true output, and the true fault against its reconstruction ``f_hat`` with the
  detection time.
* :func:`plot_ftc` (Figs 7-9): the monitored true outputs under the proposed ISMC, the regular
  SMC and no FTC, against the fault-free run, with T_r marked.
"""

from __future__ import annotations

import numpy as np

COLORS = {"fault-free": "k", "ismc": "tab:blue", "smc": "tab:orange", "noftc": "tab:red", "open-loop": "tab:blue"}
LABELS = {"ismc": "proposed ISMC", "smc": "regular SMC", "noftc": "no FTC", "open-loop": "open loop"}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_reconstruction(result, *, title: str | None = None):
    """Faulty output vs true output and fault vs reconstruction for each monitored sensor.

    Parameters
    ----------
    result : SimResult
    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _plt()
    plant = result.scenario.plant
    S = list(result.observer.monitored)
    q = len(S)
    fig, axes = plt.subplots(q, 2, figsize=(11, 2.6 * q), sharex=True, squeeze=False)
    for j, i in enumerate(S):
        name = plant.sensor_names[i]
        unit = plant.units.get(name, "")
        c = result.x @ plant.C[i]
        ax = axes[j, 0]
        ym = result.y[:, i] - result.theta() @ plant.H[i]
        ax.plot(result.t, ym, color="tab:red", lw=0.8, label=f"measured {name} - H theta")
        ax.plot(result.t, c, color="k", lw=0.8, ls="--", label=f"true {name}")
        ax.set_ylabel(f"{name} [{unit}]" if unit else name)
        ax.legend(loc="upper right", fontsize=7)
        ax = axes[j, 1]
        ax.plot(result.t, result.reconstruction_target()[:, j], color="k", lw=1.0, label="true fault f")
        ax.plot(result.t, result.f_hat[:, j], color="tab:blue", lw=0.8, label="reconstruction f_hat")
        if np.isfinite(result.flag_times[j]):
            ax.axvline(result.flag_times[j], color="tab:green", lw=0.8, ls=":",
                       label=f"flag {result.flag_times[j]:.2f} s")
        ax.set_ylabel(f"f_{name}")
        ax.legend(loc="upper right", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title or f"{result.scenario.name}: sensor fault reconstruction")
    fig.tight_layout()
    return fig


def plot_ftc(case, *, title: str | None = None):
    """Monitored true outputs under each FTC variant against the fault-free run (Figs 7-9).

    Parameters
    ----------
    case : forklift_ftc.comparison.CaseResult
    """
    plt = _plt()
    scn = case.scenario
    plant = scn.plant
    any_run = next(iter(case.runs.values()))
    S = list(any_run.observer.monitored)
    fig, axes = plt.subplots(len(S), 1, figsize=(9, 2.4 * len(S)), sharex=True, squeeze=False)
    base = case.baseline
    for j, i in enumerate(S):
        ax = axes[j, 0]
        name = plant.sensor_names[i]
        ax.plot(base.t, base.x @ plant.C[i], color=COLORS["fault-free"], lw=1.2, label="fault-free")
        for variant, res in case.runs.items():
            ax.plot(res.t, res.x @ plant.C[i], color=COLORS.get(variant, None), lw=0.9,
                    ls="-" if variant in ("ismc", "open-loop") else "--", label=LABELS.get(variant, variant))
        if np.isfinite(scn.T_r) and scn.controller is not None:
            ax.axvline(scn.T_r, color="gray", lw=0.8, ls=":", label="T_r")
        unit = plant.units.get(name, "")
        ax.set_ylabel(f"{name} [{unit}]" if unit else name)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title or f"{scn.name}: fault-tolerant control (true outputs)")
    fig.tight_layout()
    return fig


def save_case_figures(case, out_dir) -> list:
    """Write ``<name>_reconstruction.png`` and ``<name>_ftc.png`` for a case; returns the paths."""
    from pathlib import Path

    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    main = case.runs[case.main]
    for fig, suffix in ((plot_reconstruction(main), "reconstruction"), (plot_ftc(case), "ftc")):
        p = out / f"{case.scenario.name}_{suffix}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def plot_log_timeline(d, *, title: str | None = None):
    """The event timeline of a log diagnosis (:class:`forklift_ftc.io.field.LogDiagnosis`, theory
    §4.6.1): one row per monitored sensor, each event a bar from its onset to its end (to the end
    of the log while still active), threshold events red with their type guess, dropouts grey;
    the latched flag (the FTC's decision) a black mark."""
    plt = _plt()
    diag = d.diagnosis
    sensors = list(diag.sensors)
    q = max(len(sensors), 1)
    fig, ax = plt.subplots(figsize=(10, 0.6 + 0.55 * q))
    t_end = float(diag.t[-1] + d.dt) if diag.t.size else 1.0
    t_start = float(diag.t[0]) if diag.t.size else 0.0
    row = {s: q - 1 - j for j, s in enumerate(sensors)}
    shown = set()
    for e in d.events:
        y0 = row[e["sensor"]]
        end = t_end if e["end_s"] is None else e["end_s"]
        dropout = e["cause"] == "dropout"
        color = "0.55" if dropout else "tab:red"
        label = "dropout" if dropout else "threshold event"
        ax.broken_barh([(e["onset_s"], max(end - e["onset_s"], d.dt))], (y0 - 0.35, 0.7), facecolors=color,
                       label=None if label in shown else label)
        shown.add(label)
        if not dropout:
            ax.text(e["onset_s"], y0 + 0.38, e["type"], fontsize=7, va="bottom")
    for s, ft in d.flag_times.items():
        if ft is not None:
            ax.plot([ft], [row[s]], marker="v", color="k", ms=6, ls="none",
                    label=None if "latch" in shown else "flag latched")
            shown.add("latch")
    ax.set_yticks(list(row.values()))
    ax.set_yticklabels(list(row))
    ax.set_ylim(-0.6, q - 0.4 + 0.3)
    ax.set_xlim(t_start, t_end)
    ax.set_xlabel("t [s]")
    ax.grid(axis="x", alpha=0.3)
    if shown:
        ax.legend(loc="upper left", fontsize=7, ncol=3, bbox_to_anchor=(0.0, 1.0 + 0.6 / q))
    ax.set_title(title or "event timeline", pad=18)
    fig.tight_layout()
    return fig


def plot_log_fhat(d, *, title: str | None = None):
    """f_hat per monitored sensor of a log diagnosis (:class:`forklift_ftc.io.field.LogDiagnosis`)
    with the threshold ±J, the latched flag (shaded) and the events of the timeline."""
    plt = _plt()
    diag = d.diagnosis
    q = len(diag.sensors)
    fig, axes = plt.subplots(max(q, 1), 1, figsize=(10, 2.3 * max(q, 1)), sharex=True, squeeze=False)
    ev = {}
    for e in d.events:
        ev.setdefault(e["sensor"], []).append(e)
    for j, s in enumerate(diag.sensors):
        ax = axes[j, 0]
        ax.plot(diag.t, diag.f_hat[:, j], color="tab:blue", lw=0.8, label="f_hat")
        if d.J is not None:
            for sgn in (1, -1):
                ax.axhline(sgn * d.J, color="gray", lw=0.7, ls="--", label="±J" if sgn > 0 else None)
        fl = diag.flags[:, j] > 0
        if fl.any():
            ax.fill_between(diag.t, 0, 1, where=fl, transform=ax.get_xaxis_transform(), color="tab:red",
                            alpha=0.12, label="flag")
        for e in ev.get(s, ())[:4]:
            ax.axvline(e["onset_s"], color="0.4" if e["cause"] == "dropout" else "tab:red", lw=0.9, ls=":",
                       label=f"event {e['onset_s']:.3f} s: {e['type']}")
        unit = d.units.get(s, "")
        ax.set_ylabel(f"f_{s} [{unit}]" if unit else f"f_{s}")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title or "sensor fault reconstruction")
    fig.tight_layout()
    return fig


def plot_log_signals(d, *, title: str | None = None):
    """The measured sensors and inputs of a log diagnosis as the observer saw them (plant units;
    gaps = dropouts), monitored sensors with their flag time."""
    plt = _plt()
    names = list(d.sensor_names) + list(d.input_names)
    vals = np.column_stack([d.y, d.u]) if d.u.size else d.y
    fig, axes = plt.subplots(len(names), 1, figsize=(10, 1.6 * len(names)), sharex=True, squeeze=False)
    flags = d.flag_times
    for i, s in enumerate(names):
        ax = axes[i, 0]
        ax.plot(d.t, vals[:, i], color="tab:red" if flags.get(s) is not None else "k", lw=0.7)
        if flags.get(s) is not None:
            ax.axvline(flags[s], color="tab:red", lw=0.8, ls=":")
        unit = d.units.get(s, "")
        ax.set_ylabel(f"{s} [{unit}]" if unit else s, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title or "measured signals (plant units)")
    fig.tight_layout()
    return fig
