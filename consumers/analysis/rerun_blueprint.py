"""The layout an operator sees when a mission recording opens in rerun (a blueprint).

Sent with every recording and live stream (`open_recording`, `record_mission`), so a
viewer opens on it instead of rerun's automatic grid:

    ┌──────────────────────────────────┬──────────────────────────────┐
    │                                  │ current interaction (text)   │
    │  scene: 3D view on the world     ├──────────────────────────────┤
    │  frame (tf#/world): the Panda,   │ P(success) per probability   │
    │  the true object, the estimate   │ column, outcome markers      │
    │  ghost, the goal and its         ├──────────────────────────────┤
    │  acceptance region               │ σ translation [mm]           │
    │                                  ├──────────────────────────────┤
    │                                  │ σ rotation [mrad]            │
    │                                  ├──────────────────────────────┤
    │                                  │ tabs: log · running metrics  │
    └──────────────────────────────────┴──────────────────────────────┘
    time panel on the ``interaction`` timeline (``sim_time`` one click away)

The camera looks at the work area (robot base at the world origin, object and goal at
x 0.4–0.6 m) from the front right, so the arm from its base to its highest reach, the
part and the goal are in the picture. The entity paths it names are those of
`imrisk.consumers.analysis.rerun_log` (the module doc lists them).
"""

from __future__ import annotations

__all__ = ["WORLD_FRAME", "EYE_POSITION_M", "EYE_LOOK_TARGET_M", "blueprint"]

WORLD_FRAME = "tf#/world"
"""The frame every 3D entity resolves to: rerun's implicit frame of the ``/world`` entity."""

EYE_POSITION_M = (0.50, -1.02, 0.52)
"""Camera position in the world frame (m): front right of the robot, above the table."""

EYE_LOOK_TARGET_M = (0.36, 0.05, 0.26)
"""Where the camera looks (m): between the robot's base and the object/goal."""


def blueprint(*, collapse_panels: bool = True):
    """The imrisk blueprint (rerun.blueprint.Blueprint) for a mission recording.

    `collapse_panels` hides rerun's blueprint and selection side panels (more room for
    the views); the time panel stays, on the ``interaction`` timeline."""
    import rerun.blueprint as rrb

    scene = rrb.Spatial3DView(
        name="Scene (world frame)",
        origin="/world",
        contents=["+ $origin/**", "- /world/robot/panda/collision_geometries/**"],
        spatial_information=rrb.SpatialInformation(target_frame=WORLD_FRAME, show_axes=False),
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=EYE_POSITION_M,
                                       look_target=EYE_LOOK_TARGET_M, eye_up=(0.0, 0.0, 1.0)),
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.1),
        background=[32, 34, 38],
    )
    current = rrb.TextDocumentView(name="Current interaction", origin="/interaction/current")
    p_success = rrb.TimeSeriesView(name="P(success) · outcome (1 success, 0 failure)", origin="/metrics/p_success",
                                   axis_y=rrb.ScalarAxis(range=(-0.05, 1.05), zoom_lock=True),
                                   plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftBottom))
    sigma_t = rrb.TimeSeriesView(name="σ translation [mm]", origin="/metrics/sigma_mm",
                                 plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftTop))
    sigma_r = rrb.TimeSeriesView(name="σ rotation [mrad]", origin="/metrics/sigma_mrad",
                                 plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftTop))
    running = rrb.TimeSeriesView(name="Running accuracy · Brier · |calibration gap|", origin="/metrics/running",
                                 axis_y=rrb.ScalarAxis(range=(0.0, 1.0)),
                                 plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftBottom))
    log = rrb.TextLogView(name="Interaction log", origin="/log")
    mission = rrb.TextDocumentView(name="Mission", origin="/mission")
    side = rrb.Vertical(current, p_success, sigma_t, sigma_r, rrb.Tabs(log, running, mission, active_tab=0),
                        row_shares=[1.8, 1.0, 0.75, 0.75, 0.85])
    return rrb.Blueprint(
        rrb.Horizontal(scene, side, column_shares=[1.55, 1.0]),
        rrb.TimePanel(timeline="interaction", state="collapsed"),
        collapse_panels=collapse_panels,
    )
