"""The paper's reported numbers (Zhang, Yang, Bai et al., "Towards Efficient LLM Grounding for
Embodied Multi-Agent Collaboration"), typed in once from its LaTeX source, for the columns beside
ours in `experiments.reproduce`'s tables. Every value is GPT-4-Turbo over 10 seeds unless the
table says otherwise, written as the paper prints it: "mean±spread" (the paper calls the spread
the standard error; on DV-RoCoBench some spreads exceed what a standard error of 10 binary
outcomes can be, e.g. 0.9±0.32, so they may be standard deviations: compare means).

Method ids are `experiments.evaluate`'s (readjax.planning.methods); task ids are the registry's.
"""

from __future__ import annotations

METRICS = ("SR", "NQ", "ES")   # the order of the strings below


def parse(text: str) -> dict[str, tuple[float, float]]:
    """'0.9±0.32 14.4±5.95 6.2±3.12' -> {"SR": (0.9, 0.32), "NQ": (14.4, 5.95), "ES": (6.2, 3.12)}."""
    parts = text.split()
    if len(parts) != len(METRICS):
        raise ValueError(f"expected {len(METRICS)} values (SR NQ ES), got {text!r}")
    out = {}
    for name, part in zip(METRICS, parts):
        mean, spread = part.split("±")
        out[name] = (float(mean), float(spread))
    return out


# The detailed DV-RoCoBench table (appendix; "The detailed results of the comparison in different
# tasks with various difficulty levels in DV-RoCoBench"). "average": the paper's mean over the 14
# levels; its spread is the mean of the levels' spreads.
ROCO = {   # method: {level: "SR NQ ES"} as printed
    "roco": {
        "sweep/Y1_G1": "0.9±0.32 14.4±5.95 6.2±3.12",
        "sweep/Y1_G2": "1.0±0.00 24.2±4.18 8.9±1.45",
        "sweep/Y2_G2": "1.0±0.00 29.1±5.40 10.6±1.35",
        "sweep/Y2_G3": "0.7±0.48 36.7±6.63 13.5±1.27",
        "sweep/Y3_G3": "0.6±0.52 41.8±7.73 14.7±0.48",
        "sandwich/recipe1": "1.0±0.00 13.2±3.74 4.7±0.67",
        "sandwich/recipe2": "0.9±0.32 28.9±11.25 9.1±2.42",
        "sandwich/recipe3": "0.8±0.42 33.7±10.00 11.5±2.99",
        "sandwich/recipe4": "0.5±0.53 43.1±17.84 13.1±2.47",
        "sort/sort1": "1.0±0.00 3.3±0.95 1.1±0.32",
        "sort/sort2": "1.0±0.00 13.5±4.67 3.4±0.52",
        "sort/sort3": "1.0±0.00 18.6±15.10 4.9±2.60",
        "sort/sort4": "1.0±0.00 24.8±9.37 6.4±1.78",
        "sort/sort5": "1.0±0.00 38.5±9.96 7.4±2.95",
        "average": "0.89±0.19 25.99±8.06 8.25±1.74",
    },
    "react": {
        "sweep/Y1_G1": "1.0±0.00 5.5±0.50 5.5±0.50",
        "sweep/Y1_G2": "1.0±0.00 8.2±0.25 8.2±0.25",
        "sweep/Y2_G2": "1.0±0.00 10.0±0.00 10.0±0.00",
        "sweep/Y2_G3": "0.6±0.16 14.4±0.67 13.8±0.33",
        "sweep/Y3_G3": "0.4±0.16 15.2±0.25 14.9±0.32",
        "sandwich/recipe1": "1.0±0.00 4.0±0.00 4.0±0.00",
        "sandwich/recipe2": "1.0±0.00 6.0±0.00 6.0±0.00",
        "sandwich/recipe3": "0.7±0.15 12.9±2.61 10.1±1.07",
        "sandwich/recipe4": "0.6±0.16 16.7±2.60 12.5±0.75",
        "sort/sort1": "1.0±0.00 1.2±0.13 1.0±0.00",
        "sort/sort2": "0.6±0.16 14.8±4.56 7.8±1.96",
        "sort/sort3": "0.8±0.13 19.4±6.18 6.4±1.45",
        "sort/sort4": "0.8±0.13 24.0±11.31 6.1±1.49",
        "sort/sort5": "0.7±0.15 17.3±3.00 8.4±1.59",
        "average": "0.80±0.09 12.11±2.29 8.19±0.69",
    },
    "central": {
        "sweep/Y1_G1": "0.4±0.52 15.3±0.48 11.2±4.92",
        "sweep/Y1_G2": "1.0±0.00 7.8±1.99 7.8±1.99",
        "sweep/Y2_G2": "0.8±0.42 12.7±1.77 12.7±1.77",
        "sweep/Y2_G3": "0.2±0.42 14.6±0.97 14.6±0.97",
        "sweep/Y3_G3": "0.0±0.00 15.0±0.00 15.0±0.00",
        "sandwich/recipe1": "1.0±0.00 6.2±0.63 4.0±0.00",
        "sandwich/recipe2": "1.0±0.00 8.2±0.42 6.0±0.00",
        "sandwich/recipe3": "1.0±0.00 10.2±0.42 8.0±0.00",
        "sandwich/recipe4": "0.4±0.52 80.5±53.35 14.2±1.14",
        "sort/sort1": "1.0±0.00 1.0±0.00 1.0±0.00",
        "sort/sort2": "1.0±0.00 16.9±9.13 2.6±0.52",
        "sort/sort3": "1.0±0.00 8.3±4.32 2.3±0.95",
        "sort/sort4": "1.0±0.00 37.2±25.05 7.1±2.77",
        "sort/sort5": "0.6±0.52 128.4±115.99 11.0±3.97",
        "average": "0.74±0.17 25.88±15.32 8.39±1.36",
    },
    "reflexion": {
        "sweep/Y1_G1": "1.0±0.00 5.0±0.00 5.0±0.00",
        "sweep/Y1_G2": "1.0±0.00 7.0±0.00 7.0±0.00",
        "sweep/Y2_G2": "1.0±0.00 10.1±0.10 10.0±0.00",
        "sweep/Y2_G3": "0.7±0.15 14.3±0.87 12.9±0.48",
        "sweep/Y3_G3": "0.3±0.15 15.1±0.23 14.9±0.10",
        "sandwich/recipe1": "1.0±0.00 5.0±0.00 4.0±0.00",
        "sandwich/recipe2": "1.0±0.00 6.8±0.13 6.0±0.00",
        "sandwich/recipe3": "0.6±0.16 14.9±2.47 10.8±1.14",
        "sandwich/recipe4": "0.5±0.17 17.7±2.39 13.1±0.67",
        "sort/sort1": "1.0±0.00 1.2±0.13 1.0±0.00",
        "sort/sort2": "1.0±0.00 5.5±0.48 2.9±0.10",
        "sort/sort3": "1.0±0.00 6.6±0.50 4.7±0.33",
        "sort/sort4": "0.7±0.13 19.2±6.83 7.1±1.45",
        "sort/sort5": "0.8±0.13 13.9±3.27 6.9±1.43",
        "average": "0.83±0.06 10.16±1.24 7.59±0.41",
    },
    "mindagent": {
        "sweep/Y1_G1": "1.0±0.00 5.0±0.00 5.0±0.00",
        "sweep/Y1_G2": "1.0±0.00 7.1±0.10 7.1±0.10",
        "sweep/Y2_G2": "1.0±0.00 9.9±0.18 9.8±0.13",
        "sweep/Y2_G3": "0.7±0.15 13.4±0.48 13.4±0.48",
        "sweep/Y3_G3": "0.2±0.13 15.1±0.10 15.0±0.00",
        "sandwich/recipe1": "1.0±0.00 5.1±0.10 4.0±0.00",
        "sandwich/recipe2": "1.0±0.00 6.6±0.16 6.0±0.00",
        "sandwich/recipe3": "0.7±0.16 12.4±1.92 10.1±1.07",
        "sandwich/recipe4": "0.6±0.16 16.5±2.24 12.7±0.72",
        "sort/sort1": "1.0±0.00 1.2±0.13 1.0±0.00",
        "sort/sort2": "1.0±0.00 6.1±1.12 3.2±0.33",
        "sort/sort3": "0.8±0.13 11.1±3.70 6.2±1.54",
        "sort/sort4": "0.9±0.10 22.6±9.62 5.9±1.12",
        "sort/sort5": "0.8±0.13 18.0±4.12 7.8±1.35",
        "average": "0.84±0.07 10.72±1.71 7.66±0.49",
    },
    "read-s": {
        "sweep/Y1_G1": "1.0±0.00 10.4±0.52 5.0±0.00",
        "sweep/Y1_G2": "1.0±0.00 14.4±0.84 7.0±0.00",
        "sweep/Y2_G2": "1.0±0.00 19.9±3.28 9.4±0.70",
        "sweep/Y2_G3": "0.9±0.32 26.8±5.20 12.2±1.32",
        "sweep/Y3_G3": "0.8±0.42 31.4±3.50 14.0±0.82",
        "sandwich/recipe1": "1.0±0.00 10.5±4.74 4.2±0.42",
        "sandwich/recipe2": "1.0±0.00 14.5±2.46 6.4±0.52",
        "sandwich/recipe3": "1.0±0.00 22.1±5.22 8.9±0.88",
        "sandwich/recipe4": "1.0±0.00 27.9±8.06 11.1±1.73",
        "sort/sort1": "1.0±0.00 3.4±0.52 1.0±0.00",
        "sort/sort2": "1.0±0.00 10.8±2.53 3.1±0.32",
        "sort/sort3": "1.0±0.00 17.5±2.80 3.9±0.57",
        "sort/sort4": "1.0±0.00 21.6±7.07 3.7±0.67",
        "sort/sort5": "1.0±0.00 33.5±6.35 6.1±0.88",
        "average": "0.98±0.05 18.91±3.79 6.86±0.63",
    },
    "read-j": {
        "sweep/Y1_G1": "1.0±0.00 5.9±0.99 5.0±0.00",
        "sweep/Y1_G2": "1.0±0.00 7.6±0.70 7.0±0.00",
        "sweep/Y2_G2": "1.0±0.00 13.0±4.32 9.0±0.00",
        "sweep/Y2_G3": "1.0±0.00 16.4±6.02 11.7±1.49",
        "sweep/Y3_G3": "0.8±0.42 16.4±1.71 13.4±0.84",
        "sandwich/recipe1": "1.0±0.00 4.3±0.48 4.0±0.00",
        "sandwich/recipe2": "1.0±0.00 6.5±0.85 6.0±0.00",
        "sandwich/recipe3": "1.0±0.00 14.6±8.04 8.9±1.00",
        "sandwich/recipe4": "1.0±0.00 10.8±0.42 10.0±0.00",
        "sort/sort1": "1.0±0.00 1.1±0.32 1.1±0.32",
        "sort/sort2": "1.0±0.00 7.3±2.91 3.3±0.48",
        "sort/sort3": "1.0±0.00 8.3±3.80 3.4±0.84",
        "sort/sort4": "1.0±0.00 18.8±6.29 4.3±0.95",
        "sort/sort5": "1.0±0.00 17.3±11.87 4.4±1.26",
        "average": "0.99±0.03 10.59±3.48 6.54±0.51",
    },
}

# The Overcooked-AI table (appendix; "The detailed results of the comparison in two scenarios in
# Overcooked-AI"). The paper's critic there was trained on expert data.
OVERCOOKED = {
    "react": {"overcooked/cramped_room": "0.0±0.00 20.1±0.10 20.0±0.00",
              "overcooked/forced_coordination": "0.0±0.00 26.9±0.75 25.0±0.00",
              "average": "0.00±0.00 23.50±0.43 22.50±0.00"},
    "reflexion": {"overcooked/cramped_room": "0.0±0.00 20.0±0.00 20.0±0.00",
                  "overcooked/forced_coordination": "0.0±0.00 26.1±0.60 25.0±0.00",
                  "average": "0.00±0.00 23.05±0.30 22.50±0.00"},
    "mindagent": {"overcooked/cramped_room": "0.0±0.00 20.8±0.47 20.0±0.00",
                  "overcooked/forced_coordination": "0.0±0.00 26.9±0.80 25.0±0.00",
                  "average": "0.00±0.00 23.85±0.64 22.50±0.00"},
    "central": {"overcooked/cramped_room": "0.0±0.00 20.0±0.00 20.0±0.00",
                "overcooked/forced_coordination": "0.0±0.00 25.0±0.00 25.0±0.00",
                "average": "0.00±0.00 22.50±0.00 22.50±0.00"},
    "read-j": {"overcooked/cramped_room": "0.4±0.16 23.9±1.49 18.9±0.59",
               "overcooked/forced_coordination": "0.3±0.15 27.2±0.53 24.8±0.20",
               "average": "0.35±0.16 25.55±1.01 21.85±0.40"},
}

# Table 1: sandwich/recipe3 with a reset after n executed steps (n = 0: no reset).
DISTURBANCE = {
    0: {"read-s": "1.0±0.00 22.1±1.65 8.9±0.28", "roco-l": "0.9±0.10 44.7±4.90 12.0±0.54",
        "roco-p": "0.8±0.13 33.7±3.16 11.5±0.95", "roco": "0.8±0.13 33.7±3.16 11.5±0.95"},
    1: {"read-s": "1.0±0.00 39.7±5.30 10.4±0.34", "roco-l": "0.8±0.13 55.3±2.63 14.1±0.28",
        "roco-p": "0.9±0.10 33.6±2.03 12.5±0.73", "roco": "0.7±0.15 46.3±3.60 13.9±0.43"},
    2: {"read-s": "1.0±0.00 44.9±4.34 12.5±0.34", "roco-l": "0.3±0.15 53.4±2.28 14.8±0.20",
        "roco-p": "0.8±0.13 35.2±0.98 14.3±0.26", "roco": "0.5±0.16 61.2±11.95 14.2±0.44"},
    3: {"read-s": "1.0±0.0 49.1±4.53 13.4±0.54", "roco-l": "0.0±0.00 75.9±6.91 15.0±0.00",
        "roco-p": "0.5±0.17 40.0±2.94 14.3±0.26", "roco": "0.0±0.00 74.8±10.79 15.0±0.00"},
}

# Table 2: sweep/Y3_G3, with plan refinement (multi-step) and without it (single-step).
SINGLE_STEP = {
    "read-j": "0.8±0.13 16.4±0.54 13.4±0.27", "read-j-single": "0.6±0.16 19.1±1.25 14.1±0.28",
    "read-s": "0.8±0.13 31.4±1.11 14.0±0.26", "read-s-single": "0.6±0.16 35.1±1.16 14.5±0.17",
}

# Table 7: sweep/Y3_G3 with critics trained on mixes of LLM-policy and optimal (expert) samples,
# keyed here by the LLM policy's percentage. The paper prints rows "0%:100%", "50%:50%",
# "100%:0%"; its caption says the first number is the LLM policy's share, a commented-out draft in
# its source says the first is the optimal policy's. The numbers decide for the draft: the
# "0%:100%" rows (ReAd-J 0.8±0.13 16.4±0.54 13.4±0.27, ReAd-S 0.8±0.13 31.4±1.11 14.0±0.26) are
# Table 2's multi-step rows and the main table's Y3_G3 means, whose critic the appendix trained
# on LLM-planned data only; and the text ("the inclusion of additional optimal data does not result
# in performance improvement") fits only that reading (with the caption's, 100% optimal data would
# be the best row). So the paper's "0%:100%" is 100% LLM data, its "100%:0%" 100% expert data.
DATA_MIX = {
    100: {"read-j": "0.8±0.13 16.4±0.54 13.4±0.27", "read-s": "0.8±0.13 31.4±1.11 14.0±0.26"},
    50: {"read-j": "0.6±0.16 15.8±1.12 13.9±0.35", "read-s": "0.7±0.15 29.1±0.91 13.9±0.31"},
    0: {"read-j": "0.7±0.15 17.6±1.89 13.9±0.41", "read-s": "0.5±0.17 34.2±2.18 14.3±0.30"},
}

# Tables 8 and 9: tokens (millions) for planning and for the critic's data, over the whole
# DV-RoCoBench and Overcooked-AI evaluations (None: the paper prints "-").
TOKENS = {
    "roco": {"read-s": (9, 7), "read-j": (6, 7), "roco": (24, None), "central": (15, None),
             "react": (11, None), "reflexion": (11, None), "mindagent": (13, None)},
    "overcooked": {"read-j": (1, None), "central": (2, None), "react": (4, None), "reflexion": (3, None),
                   "mindagent": (4, None)},
}

# Table 10: sweep/Y2_G3 with Llama-3.1-70B-Instruct (temperature 0, top_p 0.1).
OPEN_LLM = {
    "read-j": "0.9±0.10 13.6±0.56 11.8±0.42", "central": "0.0±0.00 15.0±0.00 15.0±0.00",
    "react": "0.4±0.16 15.0±0.00 15.0±0.00", "reflexion": "0.5±0.17 13.7±0.37 13.6±0.43",
    "mindagent": "0.7±0.15 14.3±0.15 14.3±0.15",
}
