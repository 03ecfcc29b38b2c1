"""Reads a bws .rrd recording with Rerun's own Python SDK (same release as the Rust SDK) and
prints a JSON summary: for each loop series the rows as [seq, loop_time_s, value], and the
number of rows of every other entity. Used by tests/viewer.rs."""
import json
import sys

import rerun.experimental as ex

LOOP_SERIES = {
    "/force/reference", "/force/measured", "/command/u", "/error/force", "/status/flags",
    "/force/true", "/force/drive", "/patient/height", "/patient/height_estimate",
}


def main(path: str) -> None:
    reader = ex.RrdReader(path)
    series: dict[str, list] = {}
    counts: dict[str, int] = {}
    if not reader.recordings():
        print(json.dumps({"series": {}, "counts": {}, "blueprints": len(reader.blueprints())}))
        return
    for chunk in reader.stream().to_chunks():
        ep = chunk.entity_path
        counts[ep] = counts.get(ep, 0) + chunk.num_rows
        if ep not in LOOP_SERIES:
            continue
        d = chunk.to_record_batch().to_pydict()
        for seq, t, v in zip(d["loop_seq"], d["loop_time"], d["Scalars:scalars"]):
            series.setdefault(ep, []).append([int(seq), t.total_seconds(), float(v[0])])
    for rows in series.values():
        rows.sort()
    print(json.dumps({"series": series, "counts": counts, "blueprints": len(reader.blueprints())}))


if __name__ == "__main__":
    main(sys.argv[1])
