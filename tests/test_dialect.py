"""The generated `rescue` dialect module: the same text every time, named after the dialect."""

from __future__ import annotations

from mavlink_bridge.dialect import generate, rescue


def test_two_generations_are_the_same_text_and_name_the_dialect_rescue(tmp_path):
    a = generate(tmp_path / "a").read_text()
    b = generate(tmp_path / "b").read_text()
    assert a == b
    assert 'DIALECT = "rescue"' in a
    assert not [p for p in (tmp_path / "a").iterdir() if p.name.startswith(".")]  # no work folder left
    assert rescue.MAVLINK_MSG_ID_RESCUE_OFFLOAD_COMMAND > 0
