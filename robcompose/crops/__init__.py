"""Stage 1 of the pipeline: setup recordings -> aligned, tagged RGBA crop library."""

from robcompose.crops.library import CropLibrary, NewCrop, load_library

__all__ = ["CropLibrary", "NewCrop", "load_library"]
