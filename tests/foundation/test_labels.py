"""semreg.labels: ids, colours and the Matterport3D table."""

from __future__ import annotations

import numpy as np
import pytest

from semreg.errors import LabelError
from semreg.labels import (
    LABEL_COLORS,
    LABELS,
    MP3D_CATEGORY_NAMES,
    NO_LABEL,
    NUM_CLASSES,
    check_label_set,
    colorize,
    label_id,
    label_name,
    mp3d_to_label,
)


def test_labels_order_and_ids() -> None:
    assert NUM_CLASSES == 14
    assert list(LABELS) == sorted(LABELS)
    for i, name in enumerate(LABELS):
        assert label_id(name) == i
        assert label_name(i) == name
    assert label_id("Living Room") == LABELS.index("living room")
    with pytest.raises(LabelError):
        label_id("ballroom")
    with pytest.raises(LabelError):
        label_name(14)


def test_colours_distinct() -> None:
    assert LABEL_COLORS.shape == (NUM_CLASSES, 3)
    assert len({tuple(c) for c in LABEL_COLORS.tolist()}) == NUM_CLASSES


def test_mp3d_table() -> None:
    assert mp3d_to_label("t") == label_id("bathroom")
    assert mp3d_to_label("toilet") == label_id("bathroom")
    assert mp3d_to_label("p") == label_id("outdoor")
    assert mp3d_to_label("y") == label_id("outdoor")
    assert mp3d_to_label("w") == label_id("gym")
    assert mp3d_to_label("m") == label_id("other room")
    assert mp3d_to_label("Z") == NO_LABEL
    assert mp3d_to_label("-") == NO_LABEL
    # Every raw category maps somewhere valid.
    for code in MP3D_CATEGORY_NAMES:
        assert NO_LABEL <= mp3d_to_label(code) < NUM_CLASSES
    with pytest.raises(LabelError):
        mp3d_to_label("q")


def test_check_label_set_and_colorize() -> None:
    check_label_set(LABELS)
    with pytest.raises(LabelError):
        check_label_set(LABELS[::-1])
    grid = np.array([[0, -1], [13, 5]])
    img = colorize(grid)
    assert img.shape == (2, 2, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img[0, 0], LABEL_COLORS[0])
    np.testing.assert_array_equal(img[0, 1], [255, 255, 255])
    with pytest.raises(LabelError):
        colorize(np.array([[14]]))
