"""Training adapters that only read robcompose's exports (COCO + stage-2 crop sets).

``metrics`` needs numpy and pycocotools only; ``datasets``, ``augment``, ``models``,
``engine`` and ``localize`` need the ``[train]`` extra (torch, torchvision, albumentations)
and are imported explicitly by the caller, never from here.
"""
