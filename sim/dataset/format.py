"""The on-disk format of a dataset: file names, format version and the label columns.

Layout on disk::

    DIR/manifest.json          preset, seed, versions, class names, counts and hash per split
    DIR/<split>/split.json     what the split holds (its presence marks the split complete)
    DIR/<split>/labels.npz     one row per frame (see LABEL_COLUMNS)
    DIR/<split>/frames-00000.npz   JPEG shards: ``data`` (all bytes) and ``offsets`` (n + 1)
    DIR/<split>/frames-00000.npy   or raw shards: uint8 (n, H, W, 3), memory-mapped on read
"""

from __future__ import annotations

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
SPLIT_INFO = "split.json"
LABELS = "labels.npz"

#: Columns of a split's label table, one row per frame.
LABEL_COLUMNS: dict[str, str] = {
    "frame": "frame index in the split (0..n-1)",
    "trial": "trial index in the split",
    "step": "frame index within the trial",
    "time": "seconds since the start of the trial",
    "target": "class index of the target (index in DEFINED_TARGETS); -1 for an undefined target",
    "target_name": "name of the target object",
    "target_defined": "False for an undefined (UdTg) target",
    "target_slot": "table slot of the target (0..3, left to right)",
    "segment": "segment letter (SyTj A-F; GrTj R reach, E final approach, H halted)",
    "evident": "True on the evident segment E",
    "distance": "camera-to-target distance, metres",
    "vel_x": "camera velocity x, m/s",
    "vel_y": "camera velocity y, m/s",
    "vel_z": "camera velocity z, m/s",
    "speed": "camera speed, m/s",
    "background": "background name",
    "permutation": "class index per slot as a string, e.g. '2013'",
    "undefined": "True when the scene holds the two undefined targets",
    "artifact": "none, occlusion, irrelevant, blur or illumination",
    "kind": "sytj or grtj",
    "path": "SyTj path through the segment graph (e.g. ABDE); GrTj: seat-orientation",
    "cam_x": "camera position x, m",
    "cam_y": "camera position y, m",
    "cam_z": "camera position z, m",
    "fwd_x": "camera forward x",
    "fwd_y": "camera forward y",
    "fwd_z": "camera forward z",
    "roll": "forearm roll, degrees",
}
