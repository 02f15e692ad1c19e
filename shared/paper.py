"""The paper's reported numbers (Tables II-IV, Section VI), as copied into
configs/paper_tables.json, and the names that tie our cells to its columns."""

from __future__ import annotations

import functools
import json

from shared.params import CONFIG_DIR

PAPER_TABLES = CONFIG_DIR / "paper_tables.json"
# Table I's metrics, in the paper's column order.
METRICS = ("t_a", "d_i", "L_r", "L_o", "e_d", "theta_i", "theta_r", "theta_o", "e_theta")
# Our catalog's objects under the paper's names (Table II's column groups).
PAPER_OBJECTS = {"cardboard_box": "box", "banana": "banana", "spoon": "spoon",
                 "plastic_cup": "cup"}
EXP1_MOTIONS = ("rotation", "translation")


@functools.cache
def paper_tables() -> dict:
    return json.loads(PAPER_TABLES.read_text())


def paper_cell(experiment: str, object_name: str = "cardboard_box",
               motion: str = "after_activation") -> dict:
    """The paper's numbers for one cell: {metric: [mean, std]} and "SR" (%)."""
    tables = paper_tables()
    if experiment == "I":
        return tables["experiment_I"][PAPER_OBJECTS[object_name]][motion]
    if experiment == "II":
        return tables["experiment_II"]
    raise ValueError(f"experiment {experiment!r}: I or II")
