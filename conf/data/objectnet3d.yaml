# The real ObjectNet3D: `dvc exp run -S data=objectnet3d -S data.root=/path/to/ObjectNet3D`
# (Images/, Annotations/, Image_sets/, CAD/). Train on Image_sets/train.txt, test on val.txt.
name: objectnet3d
root: ???
# The 100 classes in the dataset's order (SubCNN's fast-rcnn/lib/datasets/imagenet3d.py, by the
# dataset's author).
categories: [
  aeroplane, ashtray, backpack, basket, bed, bench, bicycle, blackboard, boat, bookshelf, bottle,
  bucket, bus, cabinet, calculator, camera, can, cap, car, cellphone, chair, clock, coffee_maker,
  comb, computer, cup, desk_lamp, diningtable, dishwasher, door, eraser, eyeglasses, fan, faucet,
  filing_cabinet, fire_extinguisher, fish_tank, flashlight, fork, guitar, hair_dryer, hammer,
  headphone, helmet, iron, jar, kettle, key, keyboard, knife, laptop, lighter, mailbox, microphone,
  microwave, motorbike, mouse, paintbrush, pan, pen, pencil, piano, pillow, plate, pot, printer,
  racket, refrigerator, remote_control, rifle, road_pole, satellite_dish, scissors, screwdriver,
  shoe, shovel, sign, skate, skateboard, slipper, sofa, speaker, spoon, stapler, stove, suitcase,
  teapot, telephone, toaster, toilet, toothbrush, train, trash_bin, trophy, tub, tvmonitor,
  vending_machine, washing_machine, watch, wheelchair
]
# Categories held out of training (their val objects stay in the test split); empty: none.
# `data=objectnet3d_novel` sets PoseFromShape's and PoseContrast's 20 novel classes.
novel_categories: []
