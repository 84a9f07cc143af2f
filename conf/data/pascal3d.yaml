# The real PASCAL3D+ release 1.1: `dvc exp run -S data=pascal3d -S data.root=/path/to/PASCAL3D+_release1.1`
name: pascal3d
root: ???
categories: [aeroplane, bicycle, boat, bottle, bus, car, chair, diningtable, motorbike, sofa, train, tvmonitor]
novel_categories: []
