"""The paper's figure set per case: trajectories in the glide-slope cone, velocities, thrusts
with their limits, mass, and critic weights (Figs. 2-14)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim_vehicle.scenario import Scenario

if TYPE_CHECKING:
    from pdg.simulate import CaseRun


def _pyplot():  # type: ignore[no-untyped-def]
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - depends on the install
        raise SystemExit("plots need matplotlib: pip install 'pdg[plots]'") from err
    return plt


def write_case_figures(run: CaseRun, scenario: Scenario, out_dir: Path) -> list[Path]:
    """Write five PNGs for one case; returns their paths."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    mission, vehicle = scenario.mission, scenario.vehicle
    law = run.records[0]["law"]
    stem = f"case{run.case_id}_{law}"
    colours = plt.cm.viridis(np.linspace(0.0, 0.95, len(run.results)))
    paths = []

    def save(fig, name: str) -> None:  # type: ignore[no-untyped-def]
        fig.suptitle(f"case {run.case_id} ({run.name}), law {law}")
        fig.tight_layout()
        path = out_dir / f"{stem}_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    fig, ax = plt.subplots(figsize=(7, 5))
    top = max(float(res.trajectory.r_m[:, 1].max()) for res in run.results) * 1.05
    z = np.linspace(mission.zf_m, top, 50)
    half = np.tan(mission.glide_slope_rad) * (z - mission.zf_m)
    ax.fill_betweenx(
        z,
        mission.target_x_m - half,
        mission.target_x_m + half,
        color="0.92",
        label="glide-slope cone",
    )
    for res, c in zip(run.results, colours, strict=True):
        ax.plot(res.trajectory.r_m[:, 0], res.trajectory.r_m[:, 1], color=c, lw=1)
    ax.plot([mission.target_x_m], [mission.zf_m], "r*", ms=10, label="target")
    ax.set(xlabel="rx [m]", ylabel="rz [m]", ylim=(min(0.0, ax.get_ylim()[0]), top))
    ax.legend(loc="upper left")
    save(fig, "trajectory")

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for res, c in zip(run.results, colours, strict=True):
        for k, ax in enumerate(axes):
            ax.plot(res.trajectory.t_s, res.trajectory.v_m_s[:, k], color=c, lw=1)
    axes[0].set_ylabel("vx [m/s]")
    axes[1].set(ylabel="vz [m/s]", xlabel="t [s]")
    save(fig, "velocity")

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    limits = (vehicle.fx_max_n, vehicle.fz_max_n)
    for res, c in zip(run.results, colours, strict=True):
        t = res.trajectory.t_s[: len(res.trajectory.force_n)]
        for k, ax in enumerate(axes):
            ax.step(t, res.trajectory.force_n[:, k], where="post", color=c, lw=1)
    for k, ax in enumerate(axes):
        for sign in (-1, 1):
            ax.axhline(sign * limits[k], color="r", ls="--", lw=1)
    axes[0].set_ylabel("Fx [N]")
    axes[1].set(ylabel="Fz [N]", xlabel="t [s]")
    save(fig, "thrust")

    fig, ax = plt.subplots(figsize=(7, 4))
    for res, c in zip(run.results, colours, strict=True):
        ax.plot(res.trajectory.t_s, res.trajectory.mass_kg, color=c, lw=1)
    ax.set(xlabel="t [s]", ylabel="mass [kg]")
    save(fig, "mass")

    with_weights = [r for r in run.results if r.trajectory.weights is not None]
    if with_weights:
        res = with_weights[len(with_weights) // 2]
        w = res.trajectory.weights
        assert w is not None
        fig, ax = plt.subplots(figsize=(7, 4))
        t = res.trajectory.t_s[: len(w)]
        for j in range(w.shape[1]):
            ax.plot(t, w[:, j], lw=1, label=f"W{j + 1}")
        ax.set(xlabel="t [s]", ylabel="critic weight", title=f"IC {len(with_weights) // 2}")
        ax.legend(ncol=4, fontsize=8)
        save(fig, "weights")
    return paths
