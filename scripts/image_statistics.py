"""Print the image-formation statistics of datasets side by side (bench.synth.image_stats), e.g. real YCB-Video
frames against synthetic ones:

    python scripts/image_statistics.py ../shared/ycbv_real:0001,0002 ../shared/ycbv_real:0000 SYNTH_ROOT

``ROOT:V1,V2`` measures only those videos of ROOT; ``--limit N`` the first N frames of each.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench.datasets import YCBVideo
from bench.errors import InputError
from bench.synth.image_stats import dataset_statistics, format_table


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="+", help="dataset roots, each optionally ROOT:VIDEO,VIDEO")
    parser.add_argument("--limit", type=int, default=None, help="frames per dataset (default all)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = parser.parse_args()
    columns = {}
    for spec in args.roots:
        root, _, videos = spec.partition(":")
        keys = None
        if videos:
            wanted = set(videos.split(","))
            keys = [frame.key for frame in YCBVideo(root) if frame.key.split("/")[0] in wanted]
        try:
            columns[spec] = dataset_statistics(root, keys, args.limit)
        except InputError as err:
            print(f"image_statistics.py: error: {err}", file=sys.stderr)
            return 2
    print(format_table(columns))
    if args.json is not None:
        args.json.write_text(json.dumps(columns, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
