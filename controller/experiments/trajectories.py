"""Fig. 10: one world's UAV trajectories in 2-D and 3-D, and the GER compute map."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sitl.model import scenario as scenario_mod

from .report import md_table, save_png, write_csv, write_md
from .runs import Context


def fig10(ctx: Context, policy_name: str) -> list[Path]:
    from controller.decision.env import RescueEnv
    from controller.policy.registry import resolve_policy

    scn = scenario_mod.load("fig10")
    seed = 0
    ctx.log(
        f"fig10: trajectories of {scn.uav.count} UAVs over {scn.episode.slots} slots, "
        f"policy {policy_name}, world 0 of seed {seed}"
    )
    env = RescueEnv(scn, 1, seed)
    policy = resolve_policy(policy_name, scn, seed, 0)
    world = env.world
    k_max = scn.k_max
    rows, paths_xy = [], []
    for slot in range(scn.episode.slots):
        areas = env.areas[0].copy()
        r = env.step(policy(env.context()))
        o = r.outcome
        paths_xy.append(o.path[0])  # (U, 4, 2)
        for u in range(scn.uav.count):
            served = "airship" if o.airship[0, u] else f"GER {int(o.ger[0, u])}" if o.ger[0, u] >= 0 else "local"
            rows.append(
                {
                    "uav": u,
                    "slot": slot,
                    "area": int(areas[u]),
                    "target": int(o.target[0, u]),
                    "served_by": served,
                    "ger": int(o.ger[0, u]),
                    "local_share": float(o.local_share[0, u]),
                    "start_x": float(o.start_xy[0, u, 0]),
                    "start_y": float(o.start_xy[0, u, 1]),
                    "end_x": float(o.end_xy[0, u, 0]),
                    "end_y": float(o.end_xy[0, u, 1]),
                    "distance_m": float(o.distance[0, u]),
                    "latency_s": float(o.latency[0, u]),
                    "success": int(bool(o.success[0, u])),
                    "energy_wh": float(o.energy_wh[0, u]),
                    "queue_wh": float(r.queue_wh[0, u]),
                    "path": ";".join(f"{x:.1f}:{y:.1f}" for x, y in o.path[0, u]),
                }
            )
    paths_xy = np.stack(paths_xy, axis=1)  # (U, I, 4, 2)

    grid = world.grid
    lo, hi = grid.bounds()
    obs_xy, obs_r, obs_h = world.obstacle_xy[0], world.obstacle_radius[0], world.obstacle_height[0]
    ger_xy, ger_f = world.ger_xy[0], world.ger_fmax[0]
    altitude = scn.uav.altitude_m
    tall = obs_h > altitude
    uav_colours = [
        "tab:red",
        "tab:blue",
        "tab:green",
        "tab:orange",
        "tab:purple",
        "tab:brown",
        "tab:pink",
        "tab:olive",
        "tab:cyan",
        "black",
    ]

    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    fig = Figure(figsize=(20, 6.5), layout="constrained")
    ax_a = fig.add_subplot(1, 3, 1)
    ax_b = fig.add_subplot(1, 3, 2, projection="3d")
    ax_c = fig.add_subplot(1, 3, 3)
    km = 1e-3
    from matplotlib import colormaps

    cells = colormaps["tab20"]
    for b in range(grid.count):
        ax_a.add_patch(
            Rectangle(lo[b] * km, *((hi[b] - lo[b]) * km), facecolor=cells(b % 20), alpha=0.35, edgecolor="white")
        )
        cx, cy = (lo[b] + hi[b]) / 2 * km
        ax_a.text(cx, cy, str(b), ha="center", va="center", fontsize=8, color="dimgray")
    ax_a.scatter(ger_xy[:, 0] * km, ger_xy[:, 1] * km, s=4, color="black", label="GER")
    for (x, y), rad, t in zip(obs_xy, obs_r, tall):
        ax_a.add_patch(Circle((x * km, y * km), max(rad, 250.0) * km, color="firebrick" if t else "gray", alpha=0.8))
    for u in range(scn.uav.count):
        c = uav_colours[u % len(uav_colours)]
        line = paths_xy[u].reshape(-1, 2) * km
        ax_a.plot(line[:, 0], line[:, 1], color=c, linewidth=1.8, label=f"UAV {u}")
        ends = paths_xy[u, :, -1] * km
        ax_a.scatter(ends[:, 0], ends[:, 1], color=c, s=18, zorder=3)
        for i, (x, y) in enumerate(ends):
            ax_a.annotate(str(i + 1), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax_a.scatter(*paths_xy[u, 0, 0] * km, marker="^", color=c, s=50, zorder=3)
    ax_a.set_xlim(0, scn.zone.width_m * km)
    ax_a.set_ylim(0, scn.zone.height_m * km)
    ax_a.set_aspect("equal")
    ax_a.set_xlabel("east (km)")
    ax_a.set_ylabel("north (km)")
    ax_a.set_title(
        f"(a) {grid.count} subareas and 2-D trajectories ({policy_name}); "
        "numbers: slot ends; red: risk sources taller than H",
        fontsize=8,
    )
    ax_a.legend(fontsize=7, loc="upper right")

    theta = np.linspace(0, 2 * np.pi, 24)
    zs = np.array([0.0, 1.0])
    for (x, y), rad, h, t in zip(obs_xy, obs_r, obs_h, tall):
        xx = x * km + rad * km * np.cos(theta)[None, :]
        yy = y * km + rad * km * np.sin(theta)[None, :]
        zz = (zs * h)[:, None] * np.ones_like(theta)[None, :]
        ax_b.plot_surface(
            np.repeat(xx, 2, 0), np.repeat(yy, 2, 0), zz, color="firebrick" if t else "gray", alpha=0.6, linewidth=0
        )
    for u in range(scn.uav.count):
        c = uav_colours[u % len(uav_colours)]
        line = paths_xy[u].reshape(-1, 2) * km
        ax_b.plot(line[:, 0], line[:, 1], np.full(len(line), altitude), color=c, linewidth=1.8, label=f"UAV {u}")
        ends = paths_xy[u, :, -1] * km
        ax_b.scatter(ends[:, 0], ends[:, 1], np.full(len(ends), altitude), color=c, s=12)
    ax_b.scatter(ger_xy[:, 0] * km, ger_xy[:, 1] * km, np.full(len(ger_xy), scn.ger.height_m), s=3, color="black")
    ax_b.set_xlim(0, scn.zone.width_m * km)
    ax_b.set_ylim(0, scn.zone.height_m * km)
    ax_b.set_zlim(0, max(float(obs_h.max(initial=0.0)), altitude) * 1.2)
    ax_b.set_box_aspect((1, 1, 0.4))
    ax_b.set_xlabel("east (km)")
    ax_b.set_ylabel("north (km)")
    ax_b.set_zlabel("height (m)")
    ax_b.set_title(
        f"(b) 3-D trajectories at H = {altitude:g} m; cylinders: risk sources (red: taller than H, flown around)",
        fontsize=8,
    )

    used = {int(r["ger"]) for r in rows if r["ger"] >= 0}
    sc = ax_c.scatter(
        ger_xy[:, 0] * km,
        ger_xy[:, 1] * km,
        c=ger_f / 1e12,
        cmap="viridis",
        s=28,
        vmin=scn.ger.compute_hz[0] / 1e12,
        vmax=scn.ger.compute_hz[1] / 1e12,
    )
    if used:
        idx = np.array(sorted(used))
        ax_c.scatter(
            ger_xy[idx, 0] * km,
            ger_xy[idx, 1] * km,
            facecolors="none",
            edgecolors="red",
            s=90,
            linewidths=1.2,
            label="served a task",
        )
        ax_c.legend(fontsize=7, loc="upper right")
    for b in range(grid.count):
        ax_c.add_patch(Rectangle(lo[b] * km, *((hi[b] - lo[b]) * km), fill=False, edgecolor="gray", linewidth=0.6))
    fig.colorbar(sc, ax=ax_c, label="f_j^max (10^12 cycles/s)")
    ax_c.set_xlim(0, scn.zone.width_m * km)
    ax_c.set_ylim(0, scn.zone.height_m * km)
    ax_c.set_aspect("equal")
    ax_c.set_xlabel("east (km)")
    ax_c.set_ylabel("north (km)")
    ax_c.set_title(f"(c) GER compute map: {scn.ger.count} GERs coloured by f_j^max", fontsize=8)

    out = ctx.out
    cols = (
        "uav",
        "slot",
        "area",
        "target",
        "served_by",
        "ger",
        "local_share",
        "start_x",
        "start_y",
        "end_x",
        "end_y",
        "distance_m",
        "latency_s",
        "success",
        "energy_wh",
        "queue_wh",
        "path",
    )
    written = [save_png(fig, out / "fig10.png"), write_csv(out / "fig10.csv", cols, rows)]
    per_cell = np.bincount(grid.cell_of(ger_xy), weights=ger_f, minlength=grid.count) / np.maximum(
        np.bincount(grid.cell_of(ger_xy), minlength=grid.count), 1
    )
    md = [
        f"# Fig. 10 — exploration and GER compute ({scn.name}, policy {policy_name})",
        "",
        f"One world (world 0 of seed {seed}), {scn.uav.count} UAVs, {grid.count} subareas "
        f"({grid.cols}×{grid.rows}), {scn.episode.slots} slots of {scn.episode.slot_s:g} s, "
        f"{scn.obstacles.count} risk sources ({int(tall.sum())} taller than H = {altitude:g} m), "
        f"{scn.ger.count} GERs (K_max = {k_max}). Areas from the Hungarian selection (S24); "
        "targets and shares from the policy; legs from the world's path planner.",
        "",
        md_table(
            [
                "UAV",
                "slot",
                "subarea",
                "served by",
                "ς",
                "distance (km)",
                "latency (s)",
                "met deadline",
                "energy (Wh)",
                "queue after (Wh)",
            ],
            [
                [
                    r["uav"],
                    r["slot"] + 1,
                    r["area"],
                    r["served_by"],
                    f"{r['local_share']:.2f}",
                    f"{r['distance_m'] / 1e3:.2f}",
                    f"{r['latency_s']:.1f}",
                    "yes" if r["success"] else "no",
                    f"{r['energy_wh']:.2f}",
                    f"{r['queue_wh']:.2f}",
                ]
                for r in rows
            ],
        ),
        "",
        "## GER compute per subarea (mean f_j^max, 10^12 cycles/s)",
        "",
        md_table(
            ["subarea"] + [str(b) for b in range(grid.count)],
            [["mean f_j^max"] + [f"{f / 1e12:.2f}" for f in per_cell]],
        ),
    ]
    written.append(write_md(out / "fig10.md", md))
    return written
