"""Everything that touches the user's files: reading inputs, writing outputs (always atomically).

| module | owns |
|---|---|
| `userfiles.py` | reading a user's text file with one-line errors |
| `intrinsics.py`, `calibration.py` | intrinsics files (K, distortion, KITTI calib); chessboard calibration |
| `images.py` | the image extension list, natural sort, the one image reader, PNG writing |
| `frames.py` | streaming frame sources (videos, image folders, single images) with timestamps |
| `gps.py` | GPS files (CSV, GPX, NMEA), speeds at frame times, coverage |
| `kitti.py`, `kitti_splits/` | KITTI calibration, velodyne ground truth, split lists (shipped) |
| `atomic.py` | atomic writes (temp file + rename), text / JSON, output folder checks |
| `depthmaps.py` | depth as colormapped PNG, 16-bit PNG, NPY; ground-truth depth files |
| `video_writer.py` | MP4 writing (OpenCV mp4v), atomic |
| `ply.py` | PLY point clouds and camera paths |
| `trajectories.py` | TUM / KITTI trajectory files (write, read, detect) |
"""
