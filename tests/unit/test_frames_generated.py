"""hil/common/frames.py is the DBC's typed image: rendered again from the DBC it
is the checked-in file, and the codec encodes and decodes exactly its classes."""
from __future__ import annotations

import typing
from pathlib import Path

import pytest

from hil.common import codec as codec_module
from hil.common import framegen, frames, resources
from hil.common.codec import Codec, load_layout


def test_frames_py_is_what_the_dbc_renders() -> None:
    rendered = framegen.render(load_layout(codec_module.DEFAULT_DBC_PATH), resources.DBC_NAME)
    assert Path(frames.__file__).read_text(encoding="utf-8") == rendered, (
        "hil/common/frames.py is stale against the DBC: run .venv/bin/python scripts/gen_frames.py")


def test_the_codec_uses_the_generated_classes() -> None:
    codec = Codec()
    assert sorted(frames.__all__) == sorted(codec.message_names)
    for name in codec.message_names:
        generated = getattr(frames, name)
        assert codec.spec(name).cls is generated
        assert getattr(codec_module, name) is generated  # re-exported by name
        assert getattr(codec.frames, name) is generated


def test_field_types_follow_the_dbc_kinds() -> None:
    codec = Codec()
    for name in codec.message_names:
        hints = typing.get_type_hints(getattr(frames, name))
        expected = {field: codec_module.KIND_TYPES[kind]
                    for field, _, kind in codec.spec(name).fields}
        expected["counter"] = int
        assert hints == expected, name


def test_a_copy_of_the_dbc_gets_its_own_classes(tmp_path: Path) -> None:
    # another DBC file (even an identical copy) never shares the generated classes,
    # so each codec refuses the other's frames as before
    copy = tmp_path / "copy.dbc"
    copy.write_bytes(codec_module.DEFAULT_DBC_PATH.read_bytes())
    other = Codec(copy)
    cls = other.spec("TractionCommand").cls
    assert cls is not frames.TractionCommand
    assert cls._fields == frames.TractionCommand._fields
    with pytest.raises(TypeError, match="not a frame of the DBC"):
        other.encode(frames.TractionCommand(812.5, 3))


def test_a_mismatching_class_is_not_used(monkeypatch: pytest.MonkeyPatch) -> None:
    # a stale frames.py (here: one field's default changed) makes the codec build
    # the class from the DBC instead of using a class that disagrees with it
    class TractionCommand(typing.NamedTuple):
        """TractionCommand (0x0C8): traction_n [N], counter"""

        traction_n: float
        counter: int = 1

    monkeypatch.setattr(frames, "TractionCommand", TractionCommand)
    # uncached: the cached layout (and every codec's classes) stays as it is
    layout = load_layout.__wrapped__(codec_module.DEFAULT_DBC_PATH)
    cls = layout.messages["TractionCommand"].cls
    assert cls is not TractionCommand and cls is not codec_module.TractionCommand
    assert cls._field_defaults == {"counter": 0}
    assert layout.messages["SteeringCommand"].cls is frames.SteeringCommand
