"""Numbers in the JSON files people read: tidied, never changed beyond 10 digits."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from rwarp.common.json_files import tidy, write_json


def test_computed_noise_is_written_as_a_person_would() -> None:
    fov = float(np.degrees(2.0 * np.arctan(np.tan(np.radians(60.0) / 2.0))))
    values = {"fov_deg": fov, "eye": (0.0, -1.1102230246251565e-16, 9.0), "ms": 6.426734999990913}
    assert tidy(values) == {"fov_deg": 60.0, "eye": [0.0, 0.0, 9.0], "ms": 6.426735}


def test_measurements_keep_their_precision(tmp_path: Path) -> None:
    epoch_ms = 1_766_500_000_123.25  # a clock's milliseconds since 1970, to a quarter ms
    values = [epoch_ms, 1.2345e-7, 0.1 + 0.2, math.inf, "text", None, True, 7]
    write_json(tmp_path / "x.json", {"values": values, "nan": math.nan})
    text = (tmp_path / "x.json").read_text()
    assert text.endswith("\n")
    read = json.loads(text)["values"]
    assert read[0] == epoch_ms and read[1] == 1.2345e-7 and read[2] == 0.3
    assert read[3:] == [math.inf, "text", None, True, 7]
    assert isinstance(read[6], bool) and isinstance(read[7], int)
