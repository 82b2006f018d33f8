# The embedded demo: runs on a fresh install with no user data.
#   .venv/bin/robcompose generate recipes/demo.yaml --out datasets/demo
# builtin:demo/... paths are demo assets rendered in code on first use into robcompose's
# cache folder (see docs/recipe.md); replace them with your own folders (relative paths are
# relative to this file).
seed: 0
count: 100
image_size: [640, 480]
library: builtin:demo/crops
backgrounds:
  - {name: lab, path: builtin:demo/lab-floor, weight: 1}
  - {name: general, path: builtin:demo/photos, weight: 1}
robots_per_image: [1, 4]
robot_types:
  sphero: {size_px: [40, 60]}
  copter: {size_px: [70, 100]}
  youbot: {size_px: [80, 120]}
splits: {train: 0.8, val: 0.2}
exports: [coco]
image_format: jpg
jpeg_quality: 90
max_occlusion: 0.3
min_visible_fraction: 0.6
allow_truncation: false
