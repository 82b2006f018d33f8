# The demo recipe with the realism options on (docs/realism.md); runs with no user data:
#   .venv/bin/robcompose preview recipes/realism.yaml --count 8 --out realism.png
seed: 0
count: 100
image_size: [640, 480]
library: builtin:demo/crops
backgrounds:
  # The lab floor seen by a tilted ceiling camera: four floor marks (image px of the 512 x 512
  # source images = floor cm), the camera 250 cm up. Robots on it are placed by floor
  # position and pasted through the camera's view of their top (docs/realism.md).
  - name: lab
    path: builtin:demo/lab-floor
    weight: 1
    camera:
      points:
        - [[60, 40], [0, 0]]
        - [[452, 40], [200, 0]]
        - [[500, 500], [200, 150]]
        - [[12, 500], [0, 150]]
      height_cm: 250
  - {name: general, path: builtin:demo/photos, weight: 1}
robots_per_image: [1, 4]
robot_types:  # size_px on sources without a camera, physical sizes on the lab floor
  sphero: {size_px: [40, 60], physical: {size_cm: [14, 16], height_cm: 7}}
  copter: {size_px: [70, 100], physical: {size_cm: [26, 30], altitude_cm: [20, 80]}}
  youbot: {size_px: [80, 120], physical: {size_cm: [33, 37], height_cm: 30}}
splits: {train: 0.8, val: 0.2}
exports: [coco]
image_format: jpg
jpeg_quality: 90
max_occlusion: 0.3
min_visible_fraction: 0.6
allow_truncation: true
max_truncated_fraction: 0.3
blending:
  modes: {alpha: 1, feather: 2, motion: 0.5, poisson: 0.25}
  feather_px: [1, 2]
  motion_px: [3, 8]
  match_sharpness: true
  colour_match: [0.1, 0.4]
  jitter: {brightness: 0.05, contrast: 0.1, saturation: 0.1}
shadows:
  probability: 0.8
  offset: [0.04, 0.12]
  blur: [0.03, 0.06]
  strength: [0.25, 0.5]
# Decoys need a COCO instances file and its images, e.g. the 53 real COCO images beside a
# development checkout (paths relative to this file):
# decoys:
#   annotations: ../../shared/realdata/coco2017-ccby/instances_subset.json
#   images: ../../shared/realdata/coco2017-ccby
#   per_image: [0, 3]
#   size_px: [40, 140]
#   exclude_categories: [person]
