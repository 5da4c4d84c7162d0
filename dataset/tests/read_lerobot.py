"""Reads an eatr-dataset LeRobot v2.1 dataset with pyarrow, as an independent reader.

    read_lerobot.py DATASET [REWRITE_DATASET]

Prints, as JSON, what pyarrow sees in episode 1's Parquet file and in meta/info.json. With
REWRITE_DATASET (a copy of DATASET), rewrites that copy's episode 0 the way pyarrow writes
files (dictionary pages, data page v2, several row groups), so the Rust reader can be checked
on a file it did not write.
"""

import json
import sys

import pyarrow.parquet as pq

dataset = sys.argv[1]
path = f"{dataset}/data/chunk-000/episode_000001.parquet"
table = pq.read_table(path)
left = table.column("observation.images.left").to_pylist()
facts = {
    "columns": table.column_names,
    "types": {name: str(table.schema.field(name).type) for name in table.column_names},
    "rows": table.num_rows,
    "state_widths": sorted({len(v) for v in table.column("observation.state").to_pylist()}),
    "action_widths": sorted({len(v) for v in table.column("action").to_pylist()}),
    "image_fields": [f.name for f in table.schema.field("observation.images.left").type],
    "image_paths": [v["path"] for v in left],
    "png_magic": all(v["bytes"][:8] == b"\x89PNG\r\n\x1a\n" for v in left),
    "subtask": table.column("annotation.subtask").to_pylist(),
    "index": table.column("index").to_pylist(),
    "episode_index": table.column("episode_index").to_pylist(),
    "timestamp": table.column("timestamp").to_pylist(),
    "huggingface": json.loads(table.schema.metadata[b"huggingface"]),
}
with open(f"{dataset}/meta/info.json") as f:
    info = json.load(f)
facts["info"] = {k: info[k] for k in ("codebase_version", "fps", "total_frames")}

if len(sys.argv) > 2:
    copy = f"{sys.argv[2]}/data/chunk-000/episode_000000.parquet"
    pq.write_table(
        pq.read_table(copy),
        copy,
        row_group_size=2,
        data_page_version="2.0",
        use_dictionary=True,
        compression="snappy",
    )
    facts["rewritten_row_groups"] = pq.ParquetFile(copy).metadata.num_row_groups

print(json.dumps(facts))
