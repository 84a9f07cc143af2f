"""SynthPascal: the embedded default dataset, generated in the PASCAL3D+ on-disk format.

Modules: ``cad`` (procedural CAD models), ``render`` (moderngl renderer with the PASCAL3D+ camera),
``scenes`` (instances, viewpoints, backgrounds, occluders, annotations), ``writer`` (the on-disk
format), ``generate`` (the parallel, deterministic dataset generation and its summary).
"""
