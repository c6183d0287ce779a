"""A Rerun viewer layout for imagemanip's episode recordings: the world in 3D (the
candidate frusta, fused depth, contact and gripper, the EE path), the maps, the two
views and the arm's joints and force over time, the time cursor following the end.

    .venv/bin/python scripts/rerun_layout.py runs/layout.rbl
    .venv/bin/rerun runs/episode.rrd runs/layout.rbl
"""

import sys

import rerun.blueprint as rrb

# The recordings' application ids (runtime/src/recording.rs callers).
APPS = ("imagemanip-sim episode", "imagemanip-sim eval", "imagemanip run")


def layout():
    maps = rrb.Grid(*(rrb.Spatial2DView(origin=m, name=m) for m in ("A1", "D1", "A2", "D2")))
    views = rrb.Vertical(rrb.Spatial2DView(origin="world/view1/rgb", name="view 1"),
                         rrb.Spatial2DView(origin="world/view2/rgb", name="view 2"))
    arm = rrb.Vertical(rrb.TimeSeriesView(origin="arm/q", name="joints (rad)"),
                       rrb.TimeSeriesView(origin="arm/force", name="force on the EE (N)"))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(origin="world", name="world"), rrb.Vertical(maps, arm), views,
                       column_shares=[3, 3, 1.4]),
        rrb.TimePanel(timeline="time", play_state="following", state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


if __name__ == "__main__":
    out = sys.argv[1]
    for i, app in enumerate(APPS):
        layout().save(app, out if i == 0 else out.replace(".rbl", f"-{i}.rbl"))
