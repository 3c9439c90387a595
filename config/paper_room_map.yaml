# mode scale, thresholds 0 and 1: the pixels read back as the cells' values 0..100
image: paper_room_map.pgm
mode: scale
resolution: 1.0
origin:
- 0.0
- 0.0
- 0.0
negate: 0
occupied_thresh: 1.0
free_thresh: 0.0
