"""Tests of the incremental planar skill (bodies and joint evidence accumulated push by push)."""

from dataclasses import replace

import numpy as np
import pytest

from perception import synthetic as syn
from perception.planar import IncrementalPlanar

CAMERA = syn.top_down_camera(height_m=1.0)


def _sequence(name, seed, frames=45):
    rng = np.random.default_rng(seed)
    if name == "scissors":
        scene = syn.scissors_scene(rng, background_features=60)
    else:
        scene = syn.planar_chain_scene(name, rng, background_features=60)
    motion = syn.random_motion(scene, rng, num_frames=frames)
    return syn.generate(scene, motion, CAMERA, rng, bad_fraction=0.0, lost_fraction=0.0)


def _first(tracks, frames):
    return replace(
        tracks,
        uv=tracks.uv[:, :frames],
        valid=tracks.valid[:, :frames],
        colors=tracks.colors[:, :frames],
        t=tracks.t[:frames],
        xyz=None if tracks.xyz is None else tracks.xyz[:, :frames],
    )


@pytest.mark.parametrize(("name", "seed"), [("scissors", 0), ("RP", 1)])
def test_structure_built_up_over_pieces_of_the_interaction(name, seed):
    seq = _sequence(name, seed)
    inc = IncrementalPlanar()
    for frames in (2, 10, 20, 30, 45):
        result = inc.update(_first(seq.tracks, frames))
    assert result.model.ok
    match = syn.match_planar_structure(seq, result.segmentation, result.model)
    assert match.structure_ok, match
    assert match.joints_right == match.joints_expected
    # The same tracks again add nothing: the same structure.
    again = inc.update(seq.tracks)
    assert [(j.parent, j.child, j.type) for j in again.model.joints] == [
        (j.parent, j.child, j.type) for j in result.model.joints
    ]


def test_bodies_persist_from_update_to_update():
    seq = _sequence("scissors", 2)
    inc = IncrementalPlanar()
    inc.update(_first(seq.tracks, 15))
    before = inc.groups
    inc.update(seq.tracks)
    after = inc.groups
    assert len(after) >= 3  # background and the two halves
    # A body keeps its id as evidence comes in (after 15 frames one half of the
    # scissors still sat with the other's first features; they were split off and
    # joined the half they belong to).
    assert set(before) <= set(after)
    for rows in after.values():
        counts = np.bincount(seq.labels[rows] + 1)
        assert counts.max() / rows.size >= 0.95  # one true body each


def test_bad_input():
    seq = _sequence("scissors", 3, frames=10)
    inc = IncrementalPlanar()
    with pytest.raises(ValueError, match="FeatureTracks"):
        inc.update("tracks")
    assert not inc.update(_first(seq.tracks, 1)).model.ok
    inc.update(seq.tracks)
    with pytest.raises(ValueError, match="fewer than"):
        inc.update(_first(seq.tracks, 5))
    other = replace(seq.tracks, ids=seq.tracks.ids + 1000)
    with pytest.raises(ValueError, match="same features"):
        inc.update(other)
