"""Write bathy_lc_ros/data/dem/jacksboro_usgs_3arcsec.npz from matplotlib's sample DEM (see that folder's README).

The source grid is 3 arc-seconds in both axes (92.6 m north-south, 74.4 m east-west at 36.6 deg N); its rows are
resampled (bicubic) to the east-west spacing so the cells are square, turned south-up (row 0 = south), and kept
as whole metres (int16, as in the source).
"""
import math
from pathlib import Path

import numpy as np
from matplotlib import cbook
from scipy import ndimage

OUT = Path(__file__).resolve().parent.parent / "bathy_lc_ros" / "data" / "dem" / "jacksboro_usgs_3arcsec.npz"


def main() -> None:
    with np.load(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)) as z:
        elev = np.asarray(z["elevation"], dtype=np.float64)
        dx_deg, dy_deg = float(z["dx"]), float(z["dy"])
        lat = 0.5 * (float(z["ymin"]) + float(z["ymax"]))
    m_per_deg = 111_195.0  # mean Earth radius 6371 km
    dy_m = dy_deg * m_per_deg
    dx_m = dx_deg * m_per_deg * math.cos(math.radians(lat))
    ny = int((elev.shape[0] - 1) * dy_m / dx_m) + 1
    rows = np.arange(ny) * dx_m / dy_m
    cols = np.arange(elev.shape[1], dtype=np.float64)
    R, C = np.meshgrid(rows, cols, indexing="ij")
    h = ndimage.map_coordinates(elev, [R, C], order=3, mode="nearest")[::-1]  # source row 0 = north
    OUT.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(OUT, heights=np.rint(h).astype(np.int16), cell_m=np.float64(round(dx_m, 2)))
    print(f"wrote {OUT}: {h.shape[0]} x {h.shape[1]} cells of {dx_m:.2f} m, elevation {h.min():.0f}-{h.max():.0f} m")


if __name__ == "__main__":
    main()
