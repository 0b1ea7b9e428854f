"""The one place that sets how figures look: sizes for a two-column paper, fonts, line widths and resolutions.

A run's panels are drawn at :data:`PAGE_WIDTH` (both columns of a two-column paper, a figure*) where they have the
transient column beside the full horizon, else at 1.3 :data:`COLUMN_WIDTH` (one column, e.g. IEEEtran's 3.5 in, and
the legend beside it); the paper's combined figures are three panels one above the other, at their width. The fonts
in :data:`RC` so print at their nominal size without scaling. :mod:`aac_torch.outputs.figures` draws inside
``matplotlib.rc_context(RC)``. This module imports nothing from matplotlib: the settings are plain values.
"""

from __future__ import annotations

COLUMN_WIDTH = 3.5  # inches: one column of a two-column paper
PAGE_WIDTH = 7.16  # inches: both columns (a figure*)
ROW_HEIGHT = 1.55  # inches per row of axes (one physical quantity)
IMAGE_PLANE_SIZE = (3.5, 3.3)  # inches: the feature trajectories in pixels, square image

DPI = 150  # PNG resolution of a run's figures (1074 px across a page-wide figure); pdf and svg are vector graphics
FORMATS = ("png", "pdf", "svg")

LINE_WIDTH = 1.0  # the drawn run, a median
FAINT_WIDTH = 0.5  # the other runs of a small batch, and the terms beyond the top-k weights
FAINT_ALPHA = 0.2
BAND_ALPHA = 0.2  # the 10-90 % band: translucent, so the band of one signal does not hide another's median
OTHER_COLOR = "0.65"  # the weights not named in the legend

FAINT_RUNS = 20  # a batch of more runs is drawn as median and 10-90 % band; the image plane shows its first ones
TOP_WEIGHTS = 6  # weight panels name the k weights largest in magnitude at the end; the rest are grey, unnamed
SETTLED_FRACTION = 0.05  # the automatic transient window ends when |xbar| stays below this fraction of |xbar(0)|
WINDOW_MARGIN = 1.5  # ... times this margin, so the panel shows the error settle, not only reach the threshold
TRANSIENT_MAX_FRACTION = 0.5  # no transient panel when the automatic window would be longer than this of the horizon

RC = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.titley": 1.0,  # where the automatic placement puts a title (no tick labels on top), without its search
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 7,
    "legend.title_fontsize": 7,
    "legend.frameon": False,
    "lines.linewidth": LINE_WIDTH,
    "axes.linewidth": 0.6,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "mathtext.fontset": "cm",  # Computer Modern, as in the paper's text
    "font.family": "serif",
    "pdf.fonttype": 42,  # TrueType in PDFs: journals reject Type 3 fonts
    "svg.fonttype": "none",
    # no "savefig.bbox": "tight": constrained layout keeps every label and legend inside the figure, and a tight box
    # would draw each figure twice
}
