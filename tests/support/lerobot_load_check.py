"""Load a dataset with LeRobot itself and print what it saw as JSON (run by test_recording_lerobot.py).

Runs in the separate .venv-lerobot (lerobot 0.4.4), never the product's .venv:
    HF_HUB_OFFLINE=1 .venv-lerobot/bin/python tests/support/lerobot_load_check.py ROOT [INDEX ...]

Items are read at 0, the middle, the end and at every INDEX given.
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main(root: str, extra: list[int]) -> int:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/test", root=root, video_backend="torchcodec")
    out: dict = {
        "num_episodes": ds.num_episodes,
        "num_frames": ds.num_frames,
        "len": len(ds),
        "fps": ds.fps,
        "features": {
            k: {"dtype": v["dtype"], "shape": list(v["shape"]), "names": v["names"]} for k, v in ds.features.items()
        },
        "video_keys": ds.meta.video_keys,
        "episodes": [
            {
                "episode_index": int(e["episode_index"]),
                "length": int(e["length"]),
                "from": int(e["dataset_from_index"]),
                "to": int(e["dataset_to_index"]),
            }
            for e in ds.meta.episodes
        ],
        "stats_keys": sorted(ds.meta.stats.keys()) if ds.meta.stats else [],
    }
    items = {}
    for idx in (0, len(ds) // 2, len(ds) - 1, *extra):
        item = ds[idx]
        items[str(idx)] = {
            "shapes": {k: list(v.shape) for k, v in item.items() if hasattr(v, "shape")},
            "task": item["task"],
            "timestamp": float(item["timestamp"]),
            "episode_index": int(item["episode_index"]),
            "frame_index": int(item["frame_index"]),
            "numeric": {
                k: item[k].tolist()
                for k, f in ds.features.items()
                if f["dtype"] not in ("video", "image")
                and k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")
            },
            "video_mean": {k: float(item[k].mean()) for k in ds.meta.video_keys},
            "video_channel_mean": {k: item[k].mean(dim=(1, 2)).tolist() for k in ds.meta.video_keys},
        }
    out["items"] = items
    out["timestamps"] = [float(t) for t in ds.hf_dataset["timestamp"]]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], [int(a) for a in sys.argv[2:]]))
