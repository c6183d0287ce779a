"""Reads an episode recording (.rrd) back with rerun-sdk's dataframe API and prints,
as one JSON object, what it holds: per entity and component the number of instances
at the end of the episode (index `episode`), and the arm's samples on `time`.

    python read_recording.py episode.rrd
"""

import json
import sys

import rerun as rr


def instances(table, column):
    rows = [v for v in table.column(column).to_pylist() if v is not None]
    return rows


def main(path):
    with rr.server.Server(host="127.0.0.1", datasets={"recording": [path]}) as server:
        ds = server.client().get_dataset("recording")
        columns = ds.schema().component_columns()
        at_end = ds.reader(index="episode").to_arrow_table()
        arm = ds.reader(index="time").to_arrow_table()
    entities = {}
    for c in columns:
        name = f"{c.entity_path}:{c.component}"
        if name in at_end.column_names:
            rows = instances(at_end, name)
            entities.setdefault(c.entity_path, {})[c.component] = len(rows[-1]) if rows else 0
    q = instances(arm, "/arm/q:Scalars:scalars")
    force = instances(arm, "/arm/force:Scalars:scalars")
    ee = instances(arm, "/world/ee:Transform3D:translation")
    strips = instances(at_end, "/world/ee_path:LineStrips3D:strips")
    print(json.dumps({
        "episodes": at_end.num_rows,
        "entities": entities,
        "arm": {"q": len(q), "q_width": sorted({len(r) for r in q}), "force": len(force),
                "force_width": sorted({len(r) for r in force}), "ee": len(ee),
                "ee_path_points": len(strips[-1][0]) if strips else 0},
    }))


if __name__ == "__main__":
    main(sys.argv[1])
