"""The 12 PASCAL3D+ categories, in the dataset's order, and their CAD model counts."""

CATEGORIES: tuple[str, ...] = (
    "aeroplane", "bicycle", "boat", "bottle", "bus", "car",
    "chair", "diningtable", "motorbike", "sofa", "train", "tvmonitor",
)

CAD_COUNTS: dict[str, int] = {
    "aeroplane": 8, "bicycle": 6, "boat": 6, "bottle": 8, "bus": 6, "car": 10,
    "chair": 10, "diningtable": 6, "motorbike": 5, "sofa": 6, "train": 4, "tvmonitor": 4,
}

SHORT_NAMES: dict[str, str] = {
    "aeroplane": "aero", "bicycle": "bike", "boat": "boat", "bottle": "bottle", "bus": "bus",
    "car": "car", "chair": "chair", "diningtable": "dtable", "motorbike": "mbike", "sofa": "sofa",
    "train": "train", "tvmonitor": "tv",
}
