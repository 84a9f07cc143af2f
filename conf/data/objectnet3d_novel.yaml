# ObjectNet3D with the 20 novel classes of PoseFromShape (YoungXIAO13/PoseFromShape, training.py,
# `test_cats`) and PoseContrast (YoungXIAO13/PoseContrast, src/train.py, `test_classes`) held out of
# training and kept in the test split: category-agnostic pose on classes never trained on.
# `dvc exp run -S data=objectnet3d_novel -S data.root=/path/to/ObjectNet3D`
defaults:
  - objectnet3d
  - _self_

novel_categories: [
  bed, bookshelf, calculator, cellphone, computer, door, filing_cabinet, guitar, iron, knife,
  microwave, pen, pot, rifle, shoe, slipper, stove, toilet, tub, wheelchair
]
