"""What a tuning run leaves behind (docs/tuning.md §3): the identified values against the plant's (when it is the
emulated one), the step-response table, the plot, the DCF and the scenario's axis gains."""
from __future__ import annotations

import math
from pathlib import Path

from devices import epos2 as E
from drivers.tuning import TuningResult

IDENTIFIED = (("resistance", "R", "ohm", 1.0), ("inductance", "L", "mH", 1e3), ("inertia", "J", "kg m^2", 1.0),
              ("viscous", "b", "N m s/rad", 1.0), ("coulomb", "c", "N m", 1.0), ("offset", "d", "N m", 1.0))


def identified_table(result: TuningResult, truth: dict | None = None) -> list[str]:
    """One row per identified value; with `truth` (the emulated plant's values) the error too."""
    lines = [f"{'':<4}{'identified':>14}{'true':>14}{'error':>9}  unit"]
    for attr, sym, unit, scale in IDENTIFIED:
        v = getattr(result.identified, attr) * scale
        t = None if truth is None else truth.get(attr)
        if t is None:
            lines.append(f"{sym:<4}{v:>14.5g}{'':>14}{'':>9}  {unit}")
        else:
            t *= scale
            err = f"{100 * (v - t) / t:+.1f} %" if t else f"{v - t:+.4f}"
            lines.append(f"{sym:<4}{v:>14.5g}{t:>14.5g}{err:>9}  {unit}")
    if truth is not None and "inertia_locked" in truth:
        v, t = result.identified.inertia, truth["inertia_locked"]
        lines.append(f"{'':<4}{'':>14}{t:>14.5g}{100 * (v - t) / t:>+7.1f} %  kg m^2 with the other joints locked "
                     f"(J above: with them free)")
    return lines


def response_table(result: TuningResult) -> list[str]:
    lines = [f"{'response':<24}{'rise ms':>10}{'(design)':>10}{'overshoot':>11}{'(design)':>10}{'settle ms':>11}"
             f"{'(design)':>10}"]
    for r in result.responses:
        m, p = r.metrics, r.predicted_metrics
        lines.append(f"{r.name:<24}{1e3 * m['rise_s']:>10.2f}{1e3 * p['rise_s']:>10.2f}{100 * m['overshoot']:>10.1f}%"
                     f"{100 * p['overshoot']:>9.1f}%{1e3 * m['settling_s']:>11.1f}{1e3 * p['settling_s']:>10.1f}")
        if "max_following_error_rad" in m:
            lines.append(f"{'  max following error':<24}{1e3 * m['max_following_error_rad']:>10.3f} mrad"
                         f" (design {1e3 * p['max_following_error_rad']:.3f} mrad)")
    return lines


def axis_gains_toml(result: TuningResult) -> str:
    g = result.gains
    si = g.si
    return ("# from rig tune: the EPOS2's regulator gains in firmware units (docs/tuning.md §3)\n"
            "[driver.axis]\n"
            f"current_gains = [{g.current[0]}, {g.current[1]}]          # K_P {si['current'][0]:.4g} V/A, K_I {si['current'][1]:.4g} V/(A s)\n"
            f"velocity_gains = [{g.velocity[0]}, {g.velocity[1]}]        # {si['velocity'][0]:.4g} N m s/rad, {si['velocity'][1]:.4g} N m/rad at the joint\n"
            f"position_gains = [{', '.join(str(v) for v in g.position)}]  # {si['position'][0]:.4g} N m/rad, "
            f"{si['position'][1]:.4g} N m/(rad s), {si['position'][2]:.4g} N m s/rad; feed-forward "
            f"{si['position'][3]:.4g} N m s/rad, {si['position'][4]:.4g} kg m^2\n")


def dcf(result: TuningResult, node_id: int) -> str:
    g = result.gains
    values = {(0x60F6, 1): g.current[0], (0x60F6, 2): g.current[1], (0x60F9, 1): g.velocity[0],
              (0x60F9, 2): g.velocity[1], **{(0x60FB, k + 1): v for k, v in enumerate(g.position)}}
    return E.dcf_text(node_id, values)


def plot(result: TuningResult, out: Path, title: str) -> Path:
    """Identification fits (top) and the verification responses against the design (bottom)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    fig, ax = plt.subplots(2, 3, figsize=(14, 7.5))
    w = result.fits["winding"]
    ax[0, 0].plot(1e3 * w["t"], w["demand"], "k--", label="demand")
    ax[0, 0].plot(1e3 * w["t"], w["current"], ".-", label="current (I part off)")
    ax[0, 0].set(title=f"winding: R {result.identified.resistance:.3f} ohm, L {1e3 * result.identified.inductance:.3f} mH",
                 xlabel="ms", ylabel="A")
    f = result.fits["friction"]
    ws = np.linspace(min(f["velocity"]), max(f["velocity"]), 200)
    ax[0, 1].plot(f["velocity"], f["torque"], "o", label="steady runs")
    ax[0, 1].plot(ws, f["b"] * ws + f["c"] * np.sign(ws) + f["d"], "-", label="b w + c sgn w + d")
    ax[0, 1].set(title=f"friction: b {f['b']:.3f} N m s/rad, c {f['c']:.3f} N m", xlabel="rad/s", ylabel="N m")
    i = result.fits["inertia"]
    ax[0, 2].plot(i["t"], 1e3 * i["position"], ".", label="recorded")
    ax[0, 2].plot(i["t"], 1e3 * i["model"], "-", label=f"model, J = {result.identified.inertia:.4f} kg m^2")
    ax[0, 2].set(title="inertia: current pulses", xlabel="s", ylabel="mrad")
    for k, r in enumerate(result.responses):
        a = ax[1, k]
        scale = 1e3 if r.unit == "rad" else 1.0
        unit = "mrad" if r.unit == "rad" else r.unit
        tt = 1e3 * r.t
        a.plot(tt, scale * r.command, "k--", label="command")
        a.plot(tt, scale * r.predicted, "-", label="design")
        a.plot(tt, scale * r.measured, ".-", ms=3, label="measured")
        m = r.metrics
        a.set(title=f"{r.name}: rise {1e3 * m['rise_s']:.2f} ms, overshoot {100 * m['overshoot']:.1f} %",
              xlabel="ms", ylabel=unit)
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def within(result: TuningResult, truth: dict, tol: float) -> dict:
    """Per identified value with a true one: |error| <= tol (relative)."""
    return {k: abs(getattr(result.identified, k) - v) <= tol * abs(v) for k, v in truth.items()
            if v and not math.isnan(v) and hasattr(result.identified, k)}
