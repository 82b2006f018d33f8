"""robcompose: exact-label synthetic training data for two-stage CNN robot localization.

Pipeline (one package per stage, data flows one way):
``crops`` (recordings -> aligned RGBA crop library) -> ``compose`` (plan -> render)
-> ``export`` (COCO, TFRecord, YOLO, stage-2 crops) -> ``train`` (adapters reading exports).
"""

__version__ = "0.1.0"
