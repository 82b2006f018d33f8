"""Training adapters that only read robcompose's exports (COCO + stage-2 crop sets).

``metrics`` needs numpy and pycocotools only; ``datasets``, ``augment``, ``models``,
``engine``, ``evaluate`` and ``localize`` need the ``[train]`` extra (torch, torchvision,
albumentations, matplotlib) and are imported explicitly by the caller, never from here.
"""

import os

# albumentations asks PyPI for a newer version when imported; robcompose never goes online
# at run time (and an offline machine would wait for the request to time out).
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
