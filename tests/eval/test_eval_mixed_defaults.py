"""The reproduction trains on the applied previous actions, falling back where data lacks them."""

from __future__ import annotations

from locodata.dataset.synthetic import make_synthetic_dataset
from locodata.paper.pipeline import SCALES, scale_named, training_layout


def test_every_scale_trains_on_the_applied_action_history():
    assert {s.layout for s in SCALES.values()} == {"groq57_applied"}


def test_training_layout_falls_back_without_action_applied(tmp_path):
    scale = scale_named("small")
    noisy = make_synthetic_dataset(tmp_path / "noisy", robots=("go1",), terrains=("flat",),
                                   length=10, privileged=True)
    assert training_layout(scale, noisy) == ("groq57_applied", "")
    clean = make_synthetic_dataset(tmp_path / "clean", robots=("go1",), terrains=("flat",),
                                   length=10)
    layout, note = training_layout(scale, clean)
    assert layout == "groq57" and "no action_applied" in note
    assert training_layout(scale_named("small", layout="groq57"), clean) == ("groq57", "")
