"""Stage 1 of the pipeline: setup recordings -> aligned, tagged RGBA crop library.

The public API (what the CLI and the web app call):

- :class:`AutoCropParams`, :class:`BackgroundModel` (``fit(frames)``), :func:`segment_frame`
  -> :class:`FrameSegmentation` (full-size ``mask``, ``status``, ``message``);
- :func:`auto_crop` / :func:`manual_crop` -> :class:`CropRun` (per-frame :class:`FrameResult`
  with status, mask and the aligned :class:`NewCrop` or None; ``summary()``);
- :func:`save_crops` (append to a library), :func:`save_masks` (full-size mask PNGs);
- :func:`align_crop`, :func:`realign_crop`, :func:`suggest_heading`, :func:`track_headings`;
- inputs: :func:`open_frames`, :func:`frames_from_images`, :func:`load_backgrounds`,
  :func:`load_mask`, :func:`read_headings_csv`, :func:`check_heading`, :class:`HeadingPlan`;
- the library: :class:`CropLibrary`, :class:`NewCrop`, :func:`load_library`.
"""

from robcompose.crops.align import (
    align_crop,
    realign_crop,
    rotate_bgra,
    rotation_between,
    suggest_heading,
    track_headings,
)
from robcompose.crops.background import (
    AutoCropParams,
    BackgroundModel,
    FrameSegmentation,
    segment_frame,
)
from robcompose.crops.library import CropLibrary, NewCrop, load_library
from robcompose.crops.manual import ManualCropParams, load_mask, manual_crop
from robcompose.crops.run import (
    MASK_THRESHOLD,
    CropRun,
    FrameResult,
    HeadingPlan,
    already_cropped,
    auto_crop,
    save_crops,
    save_masks,
)
from robcompose.crops.sequence import (
    Frame,
    FrameSequence,
    check_heading,
    frames_from_images,
    load_backgrounds,
    open_frames,
    parse_tags,
    read_headings_csv,
)

__all__ = [
    "MASK_THRESHOLD",
    "AutoCropParams",
    "BackgroundModel",
    "CropLibrary",
    "CropRun",
    "Frame",
    "FrameResult",
    "FrameSegmentation",
    "FrameSequence",
    "HeadingPlan",
    "ManualCropParams",
    "NewCrop",
    "align_crop",
    "already_cropped",
    "auto_crop",
    "check_heading",
    "frames_from_images",
    "load_backgrounds",
    "load_library",
    "load_mask",
    "manual_crop",
    "open_frames",
    "parse_tags",
    "read_headings_csv",
    "realign_crop",
    "rotate_bgra",
    "rotation_between",
    "save_crops",
    "save_masks",
    "segment_frame",
    "suggest_heading",
    "track_headings",
]
