"""benchmarks/random_view_renders.py: the drawn scenes are reproducible, cover every gait and the
camera modes asked for, and the summary counts what it reads."""

import pytest
from script_loader import load_script


@pytest.fixture(scope="module")
def rv():
    return load_script("benchmarks/random_view_renders.py")


def test_the_same_clip_number_draws_the_same_scene(rv):
    a, b = rv.sample_scene(17), rv.sample_scene(17)
    assert a == b
    assert rv.sample_scene(18) != a


def test_scenes_cover_the_gaits_and_only_the_modes_asked_for(rv):
    scenes = [rv.sample_scene(i, ("pan", "track")) for i in range(40)]
    assert {s["spec"].name for s in scenes} == set(rv.GAITS)
    assert {s["camera"].mode for s in scenes} == {"pan", "track"}
    for s in scenes:
        lo, hi, dlo, dhi = rv.RANGES[s["spec"].name]
        assert lo <= s["spec"].stride_hz <= hi and dlo <= s["spec"].duty <= dhi
        if s["camera"].mode == "pan":
            assert s["camera"].azimuth_deg == 90.0  # only a tracking shot looks from elsewhere
    assert any(s["hazards"] is not None for s in scenes) and any(s["hazards"] is None for s in scenes)


def test_summary_counts_class_stride_and_silent_guesses_per_mode(rv):
    rows = [
        dict(gait="trot", read="trot", stride_hz=2.0, stride_read=2.1, mode="pan", clear=True),
        dict(gait="pace", read="pronk", stride_hz=2.0, stride_read=4.0, mode="pan", clear=True),
        dict(gait="walk", read="pace", stride_hz=1.0, stride_read=1.0, mode="pan", clear=False),
        dict(gait="bound", read="refused", stride_hz=2.0, stride_read=None, mode="static"),
    ]
    lines = rv.summary(rows)
    table = {line.split()[0]: line.split()[1:] for line in lines[1:-1]}
    assert table["pan"] == ["3", "1", "2", "2", "1"]
    assert table["static"] == ["1", "0", "0", "0", "0"]  # a row without the flag is not clear
    assert table["all"] == ["4", "1", "2", "2", "1"]
    assert "pace->pronk 1" in lines[-1] and "bound->refused 1" in lines[-1]
