"""``shapepose check <name>``: checks a user runs on the trained models of a ``dvc repro``, from
the project root, each printing Markdown tables (``docs/checks.md``).

- ``fit``: each regressor on its training objects, its validation objects and the test set;
- ``retrieval``: the regression error of the embedding against the spacing of the shape database,
  and Top-1 under other searches of the same predictions;
- ``metric``: the fitted Mahalanobis retrieval metric against its alternatives, and on CAD models
  it was not fitted on;
- ``symmetry``: Stage I's front/back flips against the half-turn symmetry of the voxel models;
- ``oracle``: retrieval with a perfect Stage II, the regression gap, and the pose error tails;
- ``gradients``: each loss term's share of the gradient at the shared backbone, and the cosines
  between the terms' gradients.
"""
