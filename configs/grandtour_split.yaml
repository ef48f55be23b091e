# The GrandTour mission split used by the LiMo paper (docs/DESIGN.md section 6). Missions not listed are "train".
# 2024-11-04-16-52-38 has no front HDR images and is excluded.
default: train
test:
  - 2024-11-02-17-18-32
  - 2024-11-03-07-57-34
  - 2024-11-03-13-51-43
  - 2024-11-18-13-22-14
  - 2024-11-18-17-31-36
  - 2024-12-09-11-53-11
val:
  - 2024-11-14-13-45-37
  - 2024-11-18-13-48-19
exclude:
  - 2024-11-04-16-52-38
