"""Figures.  Every function writes one PNG and uses the non-interactive Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from slam5g.metrics import estimator_label
from slam5g.model.environment import surface_plane
from slam5g.model.fields import UsageError
from slam5g.model.inverse import scatter_position
from slam5g.model.measurements import Measurements, parse_source
from slam5g.model.scenario import Scenario
from slam5g.model.simulate import true_trajectory

TYPE_COLOURS = {"BS": "black", "SM": "tab:blue", "MR": "tab:orange", "VR": "tab:red", "SP": "tab:purple"}
CLUTTER_COLOUR = "0.6"


def _wall_trace(va: np.ndarray, bs: np.ndarray, height: float, box: np.ndarray) -> np.ndarray | None:
    """End points (2, 2) of the wall's intersection with the plane z = height inside ``box``."""
    x_e, n = surface_plane(va, bs)
    if np.hypot(n[0], n[1]) < 1e-6:  # a horizontal surface has no trace in a horizontal plane
        return None
    # points x with n_x x + n_y y = n^T x_e - n_z height
    c = float(n @ x_e - n[2] * height)
    direction = np.array([-n[1], n[0]]) / np.hypot(n[0], n[1])
    foot = c * np.array([n[0], n[1]]) / (n[0] ** 2 + n[1] ** 2)
    half = np.max(np.abs(box)) * 2
    return np.array([foot - half * direction, foot + half * direction])


def plot_scenario(scenario: Scenario, measurements: Measurements, step: int, path: str | Path) -> Path:
    """Top view: the BS, the walls, the VAs, the true trajectory and every path's x̂ at ``step``.

    x̂ (docs/model.md §Scatter point) is computed at the true vehicle state of that step; first
    paths are drawn as filled markers, diffuse paths as small dots, clutter in grey.  Points
    outside the scene are counted in the title rather than stretching the axes.
    """
    if not 1 <= step <= len(measurements.steps):
        raise UsageError(f"--plot-step is {step}, expected 1..{len(measurements.steps)}")
    bs = scenario.bs
    states = (
        measurements.truth.trajectory
        if measurements.truth is not None
        else true_trajectory(scenario, np.random.default_rng(0))
    )
    landmarks = scenario.landmarks()
    anchors = np.array([bs, *(x for _, x in landmarks)])
    scene = np.vstack([anchors[:, :2], states[:, :2]])
    lo, hi = scene.min(axis=0), scene.max(axis=0)
    pad = 0.1 * (hi - lo).max() + 5
    lo, hi = lo - pad, hi + pad

    fig, ax = plt.subplots(figsize=(7.5, 7.5))
    height = float(states[step - 1, 2])
    for kind, x in landmarks:
        colour = TYPE_COLOURS[kind]
        if kind == "SP":
            ax.scatter(*x[:2], marker="*", s=160, color=colour, zorder=3)
            continue
        trace = _wall_trace(x, bs, height, np.array([lo, hi]))
        if trace is not None:
            ax.plot(trace[:, 0], trace[:, 1], color=colour, lw=3, alpha=0.6)
        ax.scatter(*x[:2], marker="D", s=50, facecolors="none", edgecolors=colour, zorder=3)
        ax.annotate(f"VA {kind}", x[:2], textcoords="offset points", xytext=(6, 6), color=colour)
    ax.scatter(*bs[:2], marker="^", s=140, color="black", zorder=4, label="base station")
    ax.plot(states[:, 0], states[:, 1], "k-", lw=1, label="true trajectory")
    ax.scatter(
        *states[step - 1, :2], marker="s", s=60, color="green", zorder=4, label=f"vehicle, step {step}"
    )

    outside = 0
    for cluster in measurements.steps[step - 1].clusters:
        kind = parse_source(cluster.source)[0] if cluster.source else "clutter"
        colour = TYPE_COLOURS.get(kind, CLUTTER_COLOUR)
        x_hat = scatter_position(cluster.paths, states[step - 1], bs)
        inside = np.all((x_hat[:, :2] >= lo) & (x_hat[:, :2] <= hi), axis=1)
        outside += int(np.sum(~inside))
        if kind == "BS":
            continue  # the LOS path has no scatter point (x̂ degenerates onto the BS-vehicle line)
        ax.scatter(x_hat[:1, 0], x_hat[:1, 1], s=45, color=colour, edgecolors="k", zorder=5)
        ax.scatter(x_hat[1:, 0], x_hat[1:, 1], s=12, color=colour, zorder=5)

    handles = [plt.Line2D([], [], color=TYPE_COLOURS[t], lw=3, label=f"{t} wall") for t in ("SM", "MR", "VR")]
    handles += [
        plt.Line2D([], [], marker="o", ls="", color="0.3", markeredgecolor="k", label="x̂ of a first path"),
        plt.Line2D([], [], marker="o", ls="", ms=4, color="0.3", label="x̂ of a diffuse path"),
        plt.Line2D([], [], marker="o", ls="", color=CLUTTER_COLOUR, label="x̂ of clutter"),
    ]
    ax.legend(handles=ax.get_legend_handles_labels()[0] + handles, loc="upper right", fontsize=8)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    note = f" ({outside} x̂ outside the view)" if outside else ""
    ax.set_title(f"scenario {scenario.name}: paths of step {step}{note}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


STYLE = {"all-paths": "-", "specular": "--"}
BACKEND_COLOUR = {"filter": "tab:blue", "smoother": "tab:green", "smoother-hybrid": "tab:purple"}


#: The most panels of ``map.png``: lower-ranked smoother hypotheses beyond it are left out.
MAX_MAP_PANELS = 8


def _label(m: dict) -> str:
    return f"{estimator_label(m['backend'], m.get('rank'))}, {m['likelihood']}"


def _estimate_label(est) -> str:
    return f"{estimator_label(est.backend, est.rank)}, {est.likelihood}"


def _colour(backend: str, rank: int | None = None) -> tuple[float, ...]:
    """The backend's colour; the smoothing of a lower-ranked hypothesis (rank r >= 2) a paler
    shade of it, so the ranks of ``run --hypotheses`` can be told apart."""
    base = np.asarray(matplotlib.colors.to_rgb(BACKEND_COLOUR.get(backend, "tab:gray")))
    pale = 0.0 if rank is None or rank < 2 else min(0.12 * (rank - 1), 0.75)
    return tuple(base + (1.0 - base) * pale)


def plot_gospa_per_type(metrics: list[dict], path: str | Path) -> Path:
    """GOSPA per landmark type over time, every result in one figure (the paper's Fig. "GOSPA")."""
    types = list(dict.fromkeys(t for m in metrics for t in m["gospa"]["per_type"]))
    if not types:  # a world without surfaces: nothing to split by type
        fig, ax = plt.subplots(figsize=(4.2, 3.6))
        ax.text(0.5, 0.5, "no landmarks in the truth:\nno GOSPA per type", ha="center", va="center")
        ax.set_axis_off()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return Path(path)
    fig, axes = plt.subplots(1, len(types), figsize=(4.2 * len(types), 3.6), sharey=True, squeeze=False)
    for ax, t in zip(axes[0], types, strict=True):
        for m in metrics:
            values = m["gospa"]["per_type"].get(t)
            if values is None:
                continue
            steps = np.arange(1, len(values) + 1)
            ax.plot(
                steps,
                values,
                STYLE.get(m["likelihood"], "-"),
                color=_colour(m["backend"], m.get("rank")),
                label=_label(m),
            )
        ax.set_title(f"{t}")
        ax.set_xlabel("time step")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("GOSPA [m]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_gospa_overall(metrics: list[dict], path: str | Path) -> Path:
    """Overall GOSPA (all surfaces, position only) over time (the paper's Fig. "GOSPA_VAs")."""
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for m in metrics:
        values = m["gospa"]["overall"]
        ax.plot(
            np.arange(1, len(values) + 1),
            values,
            STYLE.get(m["likelihood"], "-"),
            color=_colour(m["backend"], m.get("rank")),
            label=_label(m),
        )
    ax.set_xlabel("time step")
    ax.set_ylabel("GOSPA [m]")
    ax.set_title("overall GOSPA of the surfaces")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_maps(estimates: list, path: str | Path) -> Path:
    """The final estimated map of each result over the true landmarks, with the trajectory: the
    best hypotheses first, at most ``MAX_MAP_PANELS`` panels."""
    best = [e for e in estimates if (e.rank or 1) == 1]
    ranked = sorted((e for e in estimates if (e.rank or 1) > 1), key=lambda e: e.rank or 1)
    estimates = (best + ranked)[: max(MAX_MAP_PANELS, len(best))]
    fig, axes = plt.subplots(1, len(estimates), figsize=(5 * len(estimates), 5), squeeze=False)
    for ax, est in zip(axes[0], estimates, strict=True):
        truth = est.truth
        if truth is not None:
            ax.plot(truth.trajectory[:, 0], truth.trajectory[:, 1], "k-", lw=1, label="true trajectory")
            for t, x in truth.landmarks:
                ax.scatter(*x[:2], marker="D", s=70, facecolors="none", edgecolors=TYPE_COLOURS[t])
        traj = est.final.trajectory
        ax.plot(traj[:, 0], traj[:, 1], color="tab:cyan", lw=1, label="estimated trajectory")
        for e in est.final.map:
            ax.scatter(*e.position[:2], marker="x", s=60, color=TYPE_COLOURS.get(e.type, "k"))
            ax.annotate(e.type, e.position[:2], textcoords="offset points", xytext=(5, -10), fontsize=8)
        ax.set_title(f"{_estimate_label(est)}: final map")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
    axes[0, 0].set_ylabel("y [m]")
    handles = [
        plt.Line2D([], [], marker="D", ls="", mfc="none", color="0.3", label="true VA / scatterer"),
        plt.Line2D([], [], marker="x", ls="", color="0.3", label="estimate"),
    ]
    axes[0, 0].legend(handles=axes[0, 0].get_legend_handles_labels()[0] + handles, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_vehicle_errors(metrics: list[dict], estimates: list, path: str | Path) -> Path:
    """Position, heading and clock-bias errors over time for every result, with the bound."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    keys = [
        ("position_error", "position error [m]"),
        ("heading_error", "heading error [rad]"),
        ("clock_bias_error", "clock-bias error [m]"),
    ]
    drawn_bound = False
    for m, est in zip(metrics, estimates, strict=True):
        if est.known_vehicle:
            continue
        for ax, (key, _) in zip(axes, keys, strict=True):
            values = m["vehicle"][key]
            ax.semilogy(
                np.arange(1, len(values) + 1),
                np.maximum(values, 1e-6),
                STYLE.get(m["likelihood"], "-"),
                color=_colour(m["backend"], m.get("rank")),
                label=_label(m),
            )
        if est.bound is not None and not drawn_bound:
            std = est.bound.vehicle_std
            bounds = [np.hypot(std[:, 0], std[:, 1]), std[:, 2], std[:, 3]]
            for ax, b in zip(axes, bounds, strict=True):
                ax.semilogy(np.arange(1, len(b) + 1), b, ":", color="k", label=f"bound ({est.likelihood})")
            drawn_bound = True
    for ax, (_, label) in zip(axes, keys, strict=True):
        ax.set_xlabel("time step")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_vehicle_mae(metrics: list[dict], path: str | Path) -> Path:
    """Mean absolute errors (steps k >= 3) of position, heading and clock bias per result, the
    paper's Fig. "positioning"."""
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    keys = [
        ("position_mae", "position MAE [m]"),
        ("heading_mae", "heading MAE [rad]"),
        ("clock_bias_mae", "clock-bias MAE [m]"),
    ]
    labels = [_label(m) for m in metrics]
    for ax, (key, title) in zip(axes, keys, strict=True):
        values = [m["vehicle"][key] or 0.0 for m in metrics]
        ax.bar(
            range(len(values)),
            values,
            color=[_colour(m["backend"], m.get("rank")) for m in metrics],
            hatch=None,
            alpha=0.85,
        )
        for i, m in enumerate(metrics):
            if m["likelihood"] == "specular":
                ax.patches[i].set_hatch("//")
        ax.set_xticks(range(len(values)), labels, rotation=20, fontsize=8)
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_final_errors(estimates: list, path: str | Path) -> Path:
    """Position error over time of each result's *final* trajectory (the filter's weighted
    ancestral trajectory, the smoother's batch solution), with the batch bound."""
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    bounds_drawn = set()
    for est in estimates:
        if est.truth is None:
            continue
        err = np.linalg.norm(est.final.trajectory[:, :3] - est.truth.trajectory[:, :3], axis=1)
        ax.semilogy(
            np.arange(1, len(err) + 1),
            np.maximum(err, 1e-6),
            STYLE.get(est.likelihood, "-"),
            color=_colour(est.backend, est.rank),
            label=_estimate_label(est),
        )
        if est.backend == "smoother" and est.bound is not None and est.likelihood not in bounds_drawn:
            bounds_drawn.add(est.likelihood)  # the same graph at the truth for every rank
            b = np.hypot(est.bound.vehicle_std[:, 0], est.bound.vehicle_std[:, 1])
            ax.semilogy(np.arange(1, len(b) + 1), b, ":", color="k", label=f"batch bound ({est.likelihood})")
    ax.set_xlabel("time step")
    ax.set_ylabel("final position error [m]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_phy_step(step, phy, path: str | Path) -> Path:
    """The delay–angle power picture of one physical-layer step, with the estimated paths over it.

    The observed channel H̃ (N, N_R, N_T) is taken to the delay domain (inverse DFT over the
    subcarriers, bins of c / (N Δf)) and to the UE's beamspace (a zero-padded 2-D DFT over its
    array axes, i.e. spatial frequencies ν); the power, summed over the BS's elements, is shown
    against the delay (modulo c / Δf) and the AOA azimuth of each ν (the maximum over the ν of
    an azimuth bin).  Estimated paths are marked by their cluster's label; the true paths' delay
    and azimuth are the small grey dots.
    """
    h = np.asarray(step.observation)
    n = h.shape[0]
    rows, cols = phy.ue_array.rows, phy.ue_array.cols
    delay = np.fft.ifft(h, axis=0)  # bin i ~ delay i * c / (N Δf) modulo c / Δf
    pad = 32
    beams = np.fft.fft2(delay.reshape(n, rows, cols, -1), s=(pad, pad), axes=(1, 2))
    power = np.sum(np.abs(beams) ** 2, axis=-1)  # (N, pad, pad)
    # a[(i, j)] = exp(j2π s (i' ν_1 + j' ν_2)) peaks in DFT bin q where q / pad = s ν (mod 1)
    nu_axis = np.fft.fftfreq(pad) / phy.ue_array.spacing
    n1, n2 = np.meshgrid(nu_axis, nu_axis, indexing="ij")
    visible = n1**2 + n2**2 <= 1.0
    a = np.asarray(phy.ue_array.axes, dtype=float)
    direction = n1[..., None] * a[0] + n2[..., None] * a[1]
    az = np.arctan2(direction[..., 1], direction[..., 0])
    az_bins = np.linspace(-np.pi, np.pi, 121)
    which = np.clip(np.digitize(az, az_bins) - 1, 0, len(az_bins) - 2)
    image = np.full((n, len(az_bins) - 1), np.nan)
    for b in range(len(az_bins) - 1):
        cells = visible & (which == b)
        if np.any(cells):
            image[:, b] = power[:, cells].max(axis=1)
    empty = np.all(np.isnan(image), axis=0)  # azimuths that no ν grid point falls in
    if np.any(empty) and not np.all(empty):
        centres = 0.5 * (az_bins[1:] + az_bins[:-1])
        nearest = np.flatnonzero(~empty)[
            np.argmin(np.abs(centres[empty, None] - centres[None, ~empty]), axis=1)
        ]
        image[:, empty] = image[:, nearest]
    period = phy.unambiguous_delay
    fig, ax = plt.subplots(figsize=(9, 5.5))
    db = 10 * np.log10(image / np.nanmax(image))
    mesh = ax.imshow(
        db,
        origin="lower",
        aspect="auto",
        extent=(-np.pi, np.pi, 0.0, period),
        vmin=-50,
        vmax=0,
        cmap="viridis",
    )
    fig.colorbar(mesh, ax=ax, label="power [dB, relative]")
    ax.scatter(step.paths.aoa_az, np.mod(step.paths.toa, period), s=2, c="0.85", label="true paths")
    for z, label in zip(step.clusters.z, step.labels, strict=True):
        kind = label.split(":")[0]
        colour = TYPE_COLOURS.get(kind, CLUTTER_COLOUR)
        ax.plot(z[:, 1], np.mod(z[:, 0], period), "o", mfc="none", mec=colour, ms=7)
        ax.annotate(
            label,
            (z[0, 1], np.mod(z[0, 0], period)),
            color=colour,
            fontsize=8,
            xytext=(4, 4),
            textcoords="offset points",
        )
    ax.set_xlabel("AOA azimuth (vehicle frame) [rad]")
    ax.set_ylabel(f"delay modulo {period:.1f} m [m]")
    ax.set_title(f"step {step.k}: observed power, estimated paths by cluster label")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
