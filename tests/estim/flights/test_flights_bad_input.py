"""Bad input to the real-flights API gets the library's own error, never a raw one."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.errors import DatasetError, InsufficientDataError, InvalidInputError
from estim.flights.whole_flight import fit_whole_flights
from estim.io.flights import default_root, load_table_tennis


def test_a_root_that_is_not_a_path_is_refused():
    for bad in (123, True, 1.5):
        with pytest.raises(InvalidInputError, match="root must be a folder path"):
            load_table_tennis(bad)


@pytest.mark.parametrize("damage, match", [
    (b"\xff\xfe\x00bad bytes\n", "not UTF-8"),
    (None, "not valid CSV"),
])
def test_damaged_csv_files_name_the_file(tmp_path, damage, match):
    import shutil

    root = tmp_path / "data"
    shutil.copytree(default_root(), root)
    index = root / "shot_index.csv"
    if damage is None:
        text = index.read_text(encoding="utf-8").splitlines()
        text[1] = text[1].replace(",", ',"' + "x" * 200_000, 1)     # a field past the csv module's limit
        index.write_text("\n".join(text) + "\n", encoding="utf-8")
    else:
        index.write_bytes(damage + index.read_bytes())
    with pytest.raises(DatasetError, match=match):
        load_table_tennis(root)


def test_a_byte_order_mark_and_crlf_line_ends_are_read(tmp_path):
    import shutil

    root = tmp_path / "data"
    shutil.copytree(default_root(), root)
    for path in root.glob("*.csv"):
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))
    assert len(load_table_tennis(root).shots) == len(load_table_tennis().shots)


def test_whole_flight_fits_refuse_what_they_cannot_fit():
    with pytest.raises(InsufficientDataError, match="at least one track"):
        fit_whole_flights([])
    with pytest.raises(InvalidInputError, match="PointTrack"):
        fit_whole_flights(["not a track"])
    t = np.arange(40) * 0.008
    z = np.where(t < 0.01, 0.02 - t, 0.02 + 2.0 * (t - 0.01) - 4.9 * (t - 0.01) ** 2)   # bounce at frame 1
    p = np.column_stack([np.zeros_like(t), 3.0 * t, z])
    with pytest.raises(InsufficientDataError, match="before its first bounce"):
        fit_whole_flights([estim.PointTrack(t, p)])
