"""The paper's figure set per case: trajectories in the glide-slope cone, velocities, thrusts
with their limits, mass, and critic weights (Figs. 2-14)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim_vehicle.outcome import Trajectory
from sim_vehicle.scenario import Scenario


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, or a clear error when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - depends on the install
        raise SystemExit("plots need matplotlib: pip install 'pdg[plots]'") from err
    return plt


def write_case_figures(
    case_id: int,
    case_name: str,
    law: str,
    trajectories: Sequence[Trajectory],
    scenario: Scenario,
    out_dir: Path,
) -> list[Path]:
    """Write the figure set (five PNGs, four without weights) for one case; returns paths."""
    plt = pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    mission, vehicle = scenario.mission, scenario.vehicle
    stem = f"case{case_id}_{law}"
    colours = plt.cm.viridis(np.linspace(0.0, 0.95, len(trajectories)))
    paths = []

    def save(fig, name: str) -> None:  # type: ignore[no-untyped-def]
        fig.suptitle(f"case {case_id} ({case_name}), law {law}")
        fig.tight_layout()
        path = out_dir / f"{stem}_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    fig, ax = plt.subplots(figsize=(7, 5))
    top = max(float(tr.r_m[:, 1].max()) for tr in trajectories) * 1.05
    z = np.linspace(mission.zf_m, top, 50)
    half = np.tan(mission.glide_slope_rad) * (z - mission.zf_m)
    ax.fill_betweenx(
        z,
        mission.target_x_m - half,
        mission.target_x_m + half,
        color="0.92",
        label="glide-slope cone",
    )
    for tr, c in zip(trajectories, colours, strict=True):
        ax.plot(tr.r_m[:, 0], tr.r_m[:, 1], color=c, lw=1)
    ax.plot([mission.target_x_m], [mission.zf_m], "r*", ms=10, label="target")
    ax.set(xlabel="rx [m]", ylabel="rz [m]", ylim=(min(0.0, ax.get_ylim()[0]), top))
    ax.legend(loc="upper left")
    save(fig, "trajectory")

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for tr, c in zip(trajectories, colours, strict=True):
        for k, ax in enumerate(axes):
            ax.plot(tr.t_s, tr.v_m_s[:, k], color=c, lw=1)
    axes[0].set_ylabel("vx [m/s]")
    axes[1].set(ylabel="vz [m/s]", xlabel="t [s]")
    save(fig, "velocity")

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    limits = (vehicle.fx_max_n, vehicle.fz_max_n)
    for tr, c in zip(trajectories, colours, strict=True):
        t = tr.t_s[: len(tr.force_n)]
        for k, ax in enumerate(axes):
            ax.step(t, tr.force_n[:, k], where="post", color=c, lw=1)
    for k, ax in enumerate(axes):
        for sign in (-1, 1):
            ax.axhline(sign * limits[k], color="r", ls="--", lw=1)
    axes[0].set_ylabel("Fx [N]")
    axes[1].set(ylabel="Fz [N]", xlabel="t [s]")
    save(fig, "thrust")

    fig, ax = plt.subplots(figsize=(7, 4))
    for tr, c in zip(trajectories, colours, strict=True):
        ax.plot(tr.t_s, tr.mass_kg, color=c, lw=1)
    ax.set(xlabel="t [s]", ylabel="mass [kg]")
    save(fig, "mass")

    with_weights = [tr for tr in trajectories if tr.weights is not None]
    if with_weights:
        shown = with_weights[len(with_weights) // 2]
        w = shown.weights
        assert w is not None
        fig, ax = plt.subplots(figsize=(7, 4))
        t = shown.t_s[: len(w)]
        for j in range(w.shape[1]):
            ax.plot(t, w[:, j], lw=1, label=f"W{j + 1}")
        ax.set(xlabel="t [s]", ylabel="critic weight", title=f"IC {len(with_weights) // 2}")
        ax.legend(ncol=4, fontsize=8)
        save(fig, "weights")
    return paths
