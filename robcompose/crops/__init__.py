"""Stage 1 of the pipeline: setup recordings -> aligned, tagged RGBA crop library.

The public API (what the CLI and the web app call):

- :class:`AutoCropParams`, :class:`BackgroundModel` (``fit(frames)``), :func:`segment_frame`
  -> :class:`FrameSegmentation` (full-size ``mask``, ``status``, ``message``), and
  :func:`segment_robots` -> :class:`SceneSegmentation` (every robot of a frame);
- :func:`auto_crop` / :func:`manual_crop` -> :class:`CropRun` (per-frame :class:`FrameResult`
  with status, mask and the aligned :class:`NewCrop` or None; ``summary()``);
- :func:`save_crops` (append to a library), :func:`save_masks` (full-size mask PNGs);
- :func:`align_crop`, :func:`realign_crop`, :func:`suggest_heading`, :func:`track_headings`,
  headings by registration: :func:`suggest_from_reference` -> :class:`HeadingSuggestion`,
  :func:`align_from_reference`;
- crops made elsewhere: :func:`import_folder`, :func:`import_coco`, :func:`read_import_csv`;
- inputs: :func:`open_frames`, :func:`frames_from_images`, :func:`load_backgrounds`,
  :func:`load_mask`, :func:`read_headings_csv`, :func:`check_heading`, :class:`HeadingPlan`;
- the library: :class:`CropLibrary`, :class:`NewCrop`, :func:`load_library`.
"""

from robcompose.crops.align import (
    ExtraReference,
    HeadingSuggestion,
    align_crop,
    align_from_reference,
    heading_by_registration,
    realign_crop,
    rotate_bgra,
    rotation_between,
    suggest_from_reference,
    suggest_heading,
    track_headings,
)
from robcompose.crops.background import (
    AutoCropParams,
    BackgroundModel,
    FrameSegmentation,
    SceneSegmentation,
    segment_frame,
    segment_robots,
)
from robcompose.crops.importer import ImportLabel, import_coco, import_folder, read_import_csv
from robcompose.crops.library import CropLibrary, NewCrop, load_library
from robcompose.crops.manual import ManualCropParams, load_label_masks, load_mask, manual_crop
from robcompose.crops.run import (
    MASK_THRESHOLD,
    CropRun,
    FrameResult,
    HeadingPlan,
    adapt_min_area,
    already_cropped,
    auto_crop,
    overlapping,
    save_crops,
    save_masks,
)
from robcompose.crops.sequence import (
    Frame,
    FrameSequence,
    RobotLabel,
    check_heading,
    frames_from_images,
    load_backgrounds,
    open_frames,
    parse_tags,
    read_headings_csv,
    read_labels_csv,
)

__all__ = [
    "MASK_THRESHOLD",
    "AutoCropParams",
    "BackgroundModel",
    "CropLibrary",
    "CropRun",
    "ExtraReference",
    "Frame",
    "FrameResult",
    "FrameSegmentation",
    "FrameSequence",
    "HeadingPlan",
    "HeadingSuggestion",
    "ImportLabel",
    "ManualCropParams",
    "NewCrop",
    "RobotLabel",
    "SceneSegmentation",
    "adapt_min_area",
    "align_crop",
    "align_from_reference",
    "already_cropped",
    "auto_crop",
    "check_heading",
    "frames_from_images",
    "heading_by_registration",
    "import_coco",
    "import_folder",
    "load_backgrounds",
    "load_label_masks",
    "load_library",
    "load_mask",
    "manual_crop",
    "open_frames",
    "overlapping",
    "parse_tags",
    "read_headings_csv",
    "read_import_csv",
    "read_labels_csv",
    "realign_crop",
    "rotate_bgra",
    "rotation_between",
    "save_crops",
    "save_masks",
    "segment_frame",
    "segment_robots",
    "suggest_from_reference",
    "suggest_heading",
    "track_headings",
]
