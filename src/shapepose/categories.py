"""The categories of each dataset, in the dataset's order, and PASCAL3D+'s CAD model counts."""

from collections.abc import Iterable

CATEGORIES: tuple[str, ...] = (
    "aeroplane", "bicycle", "boat", "bottle", "bus", "car",
    "chair", "diningtable", "motorbike", "sofa", "train", "tvmonitor",
)

CAD_COUNTS: dict[str, int] = {
    "aeroplane": 8, "bicycle": 6, "boat": 6, "bottle": 8, "bus": 6, "car": 10,
    "chair": 10, "diningtable": 6, "motorbike": 5, "sofa": 6, "train": 4, "tvmonitor": 4,
}

# PASCAL3D+ categories whose models are (close to) rotationally symmetric about their vertical axis
# (bottles; round and pedestal tables), so that their pose is partly undefined: Stage I reports the
# mean pose error of the other categories beside the overall one.
ROTATIONALLY_SYMMETRIC: tuple[str, ...] = ("bottle", "diningtable")

SHORT_NAMES: dict[str, str] = {
    "aeroplane": "aero", "bicycle": "bike", "boat": "boat", "bottle": "bottle", "bus": "bus",
    "car": "car", "chair": "chair", "diningtable": "dtable", "motorbike": "mbike", "sofa": "sofa",
    "train": "train", "tvmonitor": "tv",
}

# ObjectNet3D's 100 classes in the dataset's order (alphabetical), as its author's SubCNN lists them
# (fast-rcnn/lib/datasets/imagenet3d.py, `self._classes`); the 12 PASCAL3D+ categories are among
# them, in the same relative order.
OBJECTNET3D_CATEGORIES: tuple[str, ...] = (
    "aeroplane", "ashtray", "backpack", "basket", "bed", "bench", "bicycle", "blackboard", "boat",
    "bookshelf", "bottle", "bucket", "bus", "cabinet", "calculator", "camera", "can", "cap", "car",
    "cellphone", "chair", "clock", "coffee_maker", "comb", "computer", "cup", "desk_lamp",
    "diningtable", "dishwasher", "door", "eraser", "eyeglasses", "fan", "faucet", "filing_cabinet",
    "fire_extinguisher", "fish_tank", "flashlight", "fork", "guitar", "hair_dryer", "hammer",
    "headphone", "helmet", "iron", "jar", "kettle", "key", "keyboard", "knife", "laptop", "lighter",
    "mailbox", "microphone", "microwave", "motorbike", "mouse", "paintbrush", "pan", "pen",
    "pencil", "piano", "pillow", "plate", "pot", "printer", "racket", "refrigerator",
    "remote_control", "rifle", "road_pole", "satellite_dish", "scissors", "screwdriver", "shoe",
    "shovel", "sign", "skate", "skateboard", "slipper", "sofa", "speaker", "spoon", "stapler",
    "stove", "suitcase", "teapot", "telephone", "toaster", "toilet", "toothbrush", "train",
    "trash_bin", "trophy", "tub", "tvmonitor", "vending_machine", "washing_machine", "watch",
    "wheelchair",
)

# The 20 ObjectNet3D classes held out of training for novel-category pose: PoseFromShape
# (YoungXIAO13/PoseFromShape, training.py, `test_cats`) and PoseContrast (YoungXIAO13/PoseContrast,
# src/train.py, `test_classes`) use this same list.
OBJECTNET3D_NOVEL: tuple[str, ...] = (
    "bed", "bookshelf", "calculator", "cellphone", "computer", "door", "filing_cabinet", "guitar",
    "iron", "knife", "microwave", "pen", "pot", "rifle", "shoe", "slipper", "stove", "toilet",
    "tub", "wheelchair",
)

DATASET_CATEGORIES: dict[str, tuple[str, ...]] = {
    "synth": CATEGORIES, "pascal3d": CATEGORIES, "objectnet3d": OBJECTNET3D_CATEGORIES,
}


def category_list(present: Iterable[str]) -> tuple[str, ...]:
    """The dataset category list that holds every category of ``present``: PASCAL3D+'s 12 when
    they all are PASCAL3D+ categories, else ObjectNet3D's 100 (a superset in the same order)."""
    return CATEGORIES if set(present) <= set(CATEGORIES) else OBJECTNET3D_CATEGORIES


def short_name(category: str) -> str:
    """The short column label of a category (its own name where it has no short form)."""
    return SHORT_NAMES.get(category, category)
