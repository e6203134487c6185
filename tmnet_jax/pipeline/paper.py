"""The paper's published numbers (Gao et al., TM-NET, ACM TOG 2021), for `tmnet reproduce` to print beside
a run's own. Each entry says which table it is, what the number measures and which key of this project's
evaluation report measures the same thing."""

from __future__ import annotations

CATEGORIES = ("car", "chair", "plane", "table")

TABLE_2 = {
    "title": "Table 2: shape autoencoding without colour, 12-view SSIM against the ground-truth mesh "
    "(higher is better)",
    "metric": "autoencoding.ssim_alpha",
    "rows": {
        "TM-NET": {"car": 0.914, "chair": 0.923, "plane": 0.920, "table": 0.930},
        "SDM-NET": {"car": 0.901, "chair": 0.915, "plane": 0.919, "table": 0.925},
        "IM-NET": {"car": 0.893, "chair": 0.907, "plane": 0.874, "table": 0.896},
        "BSP-Net": {"car": 0.899, "chair": 0.908, "plane": 0.869, "table": 0.919},
        "PSG": {"car": 0.724, "chair": 0.619, "plane": 0.713, "table": 0.693},
        "StructureNet": {"chair": 0.803, "table": 0.798},
    },
}

TABLE_3 = {
    "title": "Table 3: FID of renders of generated shapes against renders of the training set (lower is better)",
    "metric": "fid.value",
    "rows": {
        "TM-NET": {"car": 56.9, "chair": 46.4, "plane": 34.1, "table": 42.3},
        "VON": {"car": 83.3, "chair": 51.8},
    },
}

TABLE_4 = {
    "title": "Table 4: shape-conditioned texturing, fooling rate of a human study and LPIPS diversity "
    "(higher is better)",
    "metrics": {"fooling_rate": "tmnet study --score", "lpips": "diversity.lpips"},
    "rows": {
        "TM-NET": {"fooling_rate": 0.415, "lpips": 0.263},
        "Texture Fields": {"fooling_rate": 0.238, "lpips": 0.148},
    },
}

TABLE_5 = {
    "title": "Table 5: chair textured autoencoding SSIM by atlas resolution l (higher is better)",
    "metric": "autoencoding.ssim_color",
    "rows": {"TM-NET (chair)": {64: 0.837, 128: 0.859, 256: 0.928, 512: 0.905}},
}

FIG_19 = {
    "title": "Fig 19: the choice of seed part (the back, the paper's, against the seat); the paper shows pictures only",
    "rows": {},
}

FIG_21 = {
    "title": "Fig 21: the other parts' priors with and without the seed texture's features; the paper shows pictures "
    "only",
    "rows": {},
}

FIG_16 = {
    "title": "Fig 16: image-guided texturing, results against their guide image in its view; the paper shows "
    "pictures only",
    "rows": {},
}

PAPER = {
    "table-2": TABLE_2,
    "table-3": TABLE_3,
    "table-4": TABLE_4,
    "table-5": TABLE_5,
    "fig-16": FIG_16,
    "fig-19": FIG_19,
    "fig-21": FIG_21,
}
