"""Reference versions of tracker steps that later releases made faster, for the tests
that check each fast path gives exactly what the general code gave."""

from __future__ import annotations

import numpy as np


def along_with_clip(band, values, y_fit, offsets, rows):
    """``NeedleTracker._along`` as first written: np.clip, fresh temporaries, and the
    mask built for every position (before the in-place steps and the inside-band path)."""
    r, y_fit = rows, y_fit[rows]
    pos = (y_fit[:, None] + np.asarray(offsets, dtype=np.float64)[None, :] - band.y[0]) / (
        band.step_y
    )
    n_cols = values.shape[1]
    c0f = np.floor(pos)
    ok = (c0f >= 0) & (c0f < n_cols - 1)
    f = pos - c0f
    flat = np.clip(c0f, 0, n_cols - 2).astype(np.intp)
    flat += (r * n_cols)[:, None]
    vflat = values.reshape(-1)
    v = vflat.take(flat) * (1.0 - f) + vflat.take(flat + 1) * f
    if not band.all_inside:
        inside = band.inside_frame.reshape(-1)
        ok &= inside.take(flat) & inside.take(flat + 1)
    v[~ok] = np.nan
    return v
