"""Tests of the LK feature tracker on synthetic images with known motion."""

import cv2
import numpy as np
import pytest

from perception.tracking import FeatureTrackerCore, TrackerConfig, backproject

W, H = 320, 240
K = np.array([[300.0, 0, W / 2 - 0.5], [0, 300.0, H / 2 - 0.5], [0, 0, 1]])


def _texture(seed=0):
    """A grey image with a 100x100 textured patch at (110..210, 70..170)."""
    rng = np.random.default_rng(seed)
    img = np.full((H, W), 128, np.uint8)
    noise = cv2.GaussianBlur(rng.uniform(0, 255, (100, 100)).astype(np.float32), (0, 0), 1.5)
    noise = cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    img[70:170, 110:210] = noise
    return np.dstack([img, img // 2, 255 - img])


def _warp(img, M):
    return cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_LINEAR, borderValue=(128, 64, 127))


def test_translation_is_tracked():
    base = _texture()
    tracker = FeatureTrackerCore(K, config=TrackerConfig(max_features=200))
    n = tracker.start(base)
    assert 50 < n <= 200
    for k in range(1, 6):
        M = np.float32([[1, 0, 2.0 * k], [0, 1, -1.5 * k]])
        tracker.step(_warp(base, M), t=k / 30.0)
    tr = tracker.tracks()
    assert tr.num_frames == 6 and tr.num_features == n
    ok = tr.valid[:, -1]
    assert ok.mean() > 0.8
    d = tr.uv[ok, -1] - tr.uv[ok, 0]
    np.testing.assert_allclose(np.median(d, axis=0), [10.0, -7.5], atol=0.1)
    assert np.percentile(np.linalg.norm(d - [10.0, -7.5], axis=1), 90) < 0.3
    # Colours are sampled from the image under the feature.
    ij = np.rint(tr.uv[ok, 0]).astype(int)
    np.testing.assert_array_equal(tr.colors[ok, 0], base[ij[:, 1], ij[:, 0]])
    np.testing.assert_array_equal(tr.first_image, base)


def test_rotation_is_tracked():
    base = _texture(1)
    tracker = FeatureTrackerCore(K)
    tracker.start(base)
    centre = (160.0, 120.0)
    for k in range(1, 5):
        tracker.step(_warp(base, cv2.getRotationMatrix2D(centre, 2.0 * k, 1.0)), t=float(k))
    tr = tracker.tracks()
    ok = tr.valid[:, -1]
    assert ok.sum() > 30
    M = cv2.getRotationMatrix2D(centre, 8.0, 1.0)
    expected = tr.uv[ok, 0] @ M[:, :2].T + M[:, 2]
    err = np.linalg.norm(tr.uv[ok, -1] - expected, axis=1)
    assert np.median(err) < 0.5
    assert np.percentile(err, 80) < 1.0


def _slow_slide_errors(anchor_max_px: float, *, speed=0.3, frames=150, contrast=8.0):
    """Final x errors of features on a low-contrast texture sliding ``speed`` px a frame."""
    rng = np.random.default_rng(3)
    cells = cv2.resize(rng.random((120, 160)), (480, 360), interpolation=cv2.INTER_NEAREST)

    def frame(k):
        M = np.array([[1.0, 0.0, 60.0 + speed * k], [0.0, 1.0, 60.0]])
        g = cv2.warpAffine(cells, M, (W, H), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR)
        g = np.round(128.0 + contrast * (g - 0.5)).astype(np.uint8)
        return np.dstack([g, g, g])

    tracker = FeatureTrackerCore(
        K, config=TrackerConfig(max_features=100, anchor_max_px=anchor_max_px)
    )
    tracker.start(frame(0))
    for k in range(1, frames):
        tracker.step(frame(k), t=k / 30.0)
    tr = tracker.tracks()
    ok = tr.valid[:, -1]
    assert ok.sum() > 50
    return tr.uv[ok, -1, 0] - tr.uv[ok, 0, 0] + speed * (frames - 1)


def test_drift_correction_against_the_first_image():
    # Frame-to-frame LK accumulates its per-frame error on a slow, faint slide; the
    # refinement against the first image keeps it at the single-frame level.
    plain = np.sqrt(np.mean(_slow_slide_errors(0.0) ** 2))
    anchored = np.sqrt(np.mean(_slow_slide_errors(2.0) ** 2))
    assert plain > 0.07
    assert anchored < 0.04
    with pytest.raises(ValueError, match="anchor_max_px"):
        TrackerConfig(anchor_max_px=-1.0)


def test_occlusion_marks_lost_and_lost_stays_lost():
    base = _texture(2)
    tracker = FeatureTrackerCore(K)
    tracker.start(base)
    occluded = base.copy()
    occluded[70:170, 110:160] = (128, 64, 127)  # A plain board covers the left half.
    tracker.step(occluded, t=1.0)
    tracker.step(base, t=2.0)  # The texture comes back; lost features do not.
    tr = tracker.tracks()
    left = tr.uv[:, 0, 0] < 155
    right = tr.uv[:, 0, 0] > 165
    assert left.sum() > 10 and right.sum() > 10
    assert tr.valid[left, 1].mean() < 0.1
    assert tr.valid[right, 1].mean() > 0.9
    np.testing.assert_array_equal(tr.valid[:, 2], tr.valid[:, 1])
    assert np.all(np.isnan(tr.uv[~tr.valid]))


def test_mask_blocks_detection_and_drops_entering_features():
    base = _texture(3)
    mask = np.zeros((H, W), bool)
    mask[:, :160] = True
    tracker = FeatureTrackerCore(K, config=TrackerConfig(mask_dilation_px=0, detect_margin_px=0))
    tracker.start(base, mask=mask)
    tr = tracker.tracks()
    assert tr.num_features > 10
    assert np.all(tr.uv[:, 0, 0] >= 160) and np.any(tr.uv[:, 0, 0] < 165)
    # The arm moves in: everything left of u = 185 is now masked.
    mask2 = np.zeros((H, W), bool)
    mask2[:, :185] = True
    tracker.step(base, t=1.0, mask=mask2)
    tr = tracker.tracks()
    inside = tr.uv[:, 0, 0] < 184
    assert inside.any() and not tr.valid[inside, 1].any()
    assert tr.valid[tr.uv[:, 0, 0] > 186, 1].all()


def test_features_are_detected_a_margin_away_from_the_mask():
    """An LK window straddling the arm's edge follows the arm: detect features at least
    ``detect_margin_px`` beyond the grown mask (a disk around every masked pixel)."""
    base = _texture(3)
    mask = np.zeros((H, W), bool)
    mask[100:140, 150:170] = True  # the fingertip in front of the patch
    tracker = FeatureTrackerCore(K, config=TrackerConfig(mask_dilation_px=2, detect_margin_px=12))
    tracker.start(base, mask=mask)
    uv = tracker.tracks().uv[:, 0]
    assert len(uv) > 20
    du = np.maximum(np.maximum(150 - uv[:, 0], uv[:, 0] - 169), 0)
    dv = np.maximum(np.maximum(100 - uv[:, 1], uv[:, 1] - 139), 0)
    assert np.hypot(du, dv).min() >= 2 + 12 - 1
    # Without the margin features are found right beside the grown mask.
    plain = FeatureTrackerCore(K, config=TrackerConfig(mask_dilation_px=2, detect_margin_px=0))
    plain.start(base, mask=mask)
    uv = plain.tracks().uv[:, 0]
    du = np.maximum(np.maximum(150 - uv[:, 0], uv[:, 0] - 169), 0)
    dv = np.maximum(np.maximum(100 - uv[:, 1], uv[:, 1] - 139), 0)
    assert np.hypot(du, dv).min() < 8
    with pytest.raises(ValueError, match="detect_margin_px"):
        TrackerConfig(detect_margin_px=-1)


def test_arm_distance_is_the_least_distance_to_the_mask_over_the_valid_frames():
    """Each feature's least distance to the (ungrown) mask's pixels over its valid frames;
    None without any mask, inf for a feature the arm never came near."""
    base = _texture(3)
    tracker = FeatureTrackerCore(K, config=TrackerConfig(mask_dilation_px=2))
    tracker.start(base)
    tracker.step(base, t=1.0)
    assert tracker.tracks().arm_distance_px is None
    mask = np.zeros((H, W), bool)
    mask[100:140, 150:170] = True  # the fingertip in front of the patch
    tracker.start(base, mask=mask)
    uv0 = tracker.tracks().uv[:, 0]

    def box_distance(uv, u0, u1, v0, v1):
        du = np.maximum(np.maximum(u0 - uv[:, 0], uv[:, 0] - u1), 0)
        dv = np.maximum(np.maximum(v0 - uv[:, 1], uv[:, 1] - v1), 0)
        return np.hypot(du, dv)

    d0 = box_distance(np.rint(uv0), 150, 169, 100, 139)
    np.testing.assert_allclose(tracker.tracks().arm_distance_px, d0, atol=1.0)
    # The fingertip moves 30 px right: the least distance over both frames; then the arm
    # leaves the image: no change.
    mask2 = np.zeros((H, W), bool)
    mask2[100:140, 180:200] = True
    tracker.step(base, t=1.0, mask=mask2)
    tracker.step(base, t=2.0, mask=np.zeros((H, W), bool))
    tr = tracker.tracks()
    d1 = box_distance(np.rint(uv0), 180, 199, 100, 139)
    alive = tr.valid[:, 1]
    assert alive.sum() > 20
    np.testing.assert_allclose(tr.arm_distance_px[alive], np.minimum(d0, d1)[alive], atol=1.0)
    assert np.all(tr.arm_distance_px >= 0)
    # Never a mask with arm pixels: every distance is inf.
    tracker.start(base, mask=np.zeros((H, W), bool))
    assert np.all(np.isinf(tracker.tracks().arm_distance_px))


def test_depth_sampling_gives_camera_frame_points():
    base = _texture(4)
    depth = np.full((H, W), 0.8, np.float32)
    depth[:, :150] = np.nan  # Missing depth on the left.
    tracker = FeatureTrackerCore(K)
    tracker.start(base, depth=depth)
    tr = tracker.tracks()
    xyz = tr.xyz[:, 0]
    right = tr.uv[:, 0, 0] > 151
    np.testing.assert_allclose(xyz[right, 2], 0.8, rtol=1e-6)
    np.testing.assert_allclose(
        xyz[right, 0], (tr.uv[right, 0, 0] - K[0, 2]) / K[0, 0] * 0.8, rtol=1e-6
    )
    assert np.all(np.isnan(xyz[tr.uv[:, 0, 0] < 149]))
    np.testing.assert_allclose(backproject(K, [[K[0, 2], K[1, 2]]], [2.0]), [[0, 0, 2.0]])


def test_ids_keep_increasing_across_interactions():
    base = _texture(5)
    tracker = FeatureTrackerCore(K)
    n1 = tracker.start(base)
    tracker.start(base)
    assert tracker.tracks().ids.min() == n1


def test_bad_inputs_raise():
    tracker = FeatureTrackerCore(K)
    base = _texture(6)
    with pytest.raises(ValueError, match="start"):
        tracker.step(base, t=1.0)
    with pytest.raises(ValueError, match="uint8"):
        tracker.start(base.astype(np.float32))
    tracker.start(base)
    with pytest.raises(ValueError, match="320x240"):
        tracker.step(base[:100], t=1.0)
    with pytest.raises(ValueError, match="t:"):
        tracker.step(base, t=0.0)
    with pytest.raises(ValueError, match="mask"):
        tracker.step(base, t=1.0, mask=np.zeros((10, 10), bool))
    with pytest.raises(ValueError, match="window_size"):
        TrackerConfig(window_size=4)


def _tracks(uv, valid):
    from perception.evidence import FeatureTracks

    n, t = valid.shape
    uv = np.where(valid[..., None], uv, np.nan)
    return FeatureTracks(
        ids=np.arange(n),
        uv=uv,
        valid=valid,
        colors=np.zeros((n, t, 3), dtype=np.uint8),
        t=np.arange(t, dtype=float),
        K=np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
        image_size=(640, 480),
    )


def test_scene_moved_counts_features_that_moved_by_more_than_the_threshold():
    from perception.tracking import moving_features, scene_moved

    n, t = 100, 5
    uv = np.tile(np.array([100.0, 50.0]), (n, t, 1))
    valid = np.ones((n, t), dtype=bool)
    uv[:10, 2, 0] += 6.0  # ten features swing out and back (a spring-loaded part)
    uv[10:13, :, 1] += np.arange(t) * 3.0  # three slide 12 px (an occluding edge)
    valid[13:20, 0] = False  # lost in frame 0: their first valid frame is 1
    uv[13:20, 1:, 0] += 0.5
    tracks = _tracks(uv, valid)
    moving = moving_features(tracks, min_px=4.0)
    assert moving[:13].all() and not moving[13:].any()
    assert scene_moved(tracks, min_features=8)
    assert not scene_moved(tracks, min_features=14)
    assert not scene_moved(tracks, min_features=8, min_fraction=0.2)
    still = _tracks(np.tile(np.array([5.0, 5.0]), (n, t, 1)), np.ones((n, t), dtype=bool))
    assert not scene_moved(still)
    empty = _tracks(np.zeros((0, 3, 2)), np.zeros((0, 3), dtype=bool))
    assert not scene_moved(empty)
    with pytest.raises(ValueError, match="min_px"):
        moving_features(tracks, min_px=0.0)
    with pytest.raises(ValueError, match="min_fraction"):
        scene_moved(tracks, min_fraction=1.5)


def _corners(image, n=150):
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return cv2.goodFeaturesToTrack(gray, n, 0.01, 5, blockSize=7).reshape(-1, 2).astype(float)


def test_features_are_found_again_in_a_later_image_from_a_warped_first_image():
    """A patch turned 25 degrees and moved: LK straight from the first image misses many
    of its features, the first image warped by the predicted motion finds them all."""
    from perception.tracking import find_again

    base = _texture(2)
    M = cv2.getRotationMatrix2D((160.0, 120.0), 25.0, 1.0)
    M[:, 2] += [12.0, -6.0]
    later = _warp(base, M)
    uv0 = _corners(base)
    uv0 = uv0[np.all((uv0 > [115, 75]) & (uv0 < [205, 165]), axis=1)]  # inside the patch
    truth = uv0 @ M[:, :2].T + M[:, 2]
    H = np.vstack([M, [0.0, 0.0, 1.0]])
    guess = truth + np.random.default_rng(0).normal(0.0, 1.5, truth.shape)  # a rough prediction
    uv, found = find_again(base, later, uv0, guess, warp=H)
    assert found.mean() > 0.9
    assert np.percentile(np.linalg.norm(uv[found] - truth[found], axis=1), 90) < 0.2
    assert np.all(np.isnan(uv[~found]))
    # Unwarped, LK's window does not turn with the patch: fewer, and worse, are found.
    plain, found_plain = find_again(base, later, uv0, guess)
    err_plain = np.linalg.norm(plain[found_plain] - truth[found_plain], axis=1)
    assert found_plain.sum() < found.sum() or np.median(err_plain) > 0.2
    # Nothing is found on the mask (the arm), and a rough guess 3 px off still converges.
    mask = np.zeros((H_IMG := base.shape[0], base.shape[1]), dtype=bool)
    mask[:, 160:] = True
    uv_m, found_m = find_again(base, later, uv0, truth + 3.0, warp=H, mask=mask)
    assert found_m.any() and np.all(uv_m[found_m, 0] < 160 - 3)
    assert H_IMG == 240


def test_find_again_refuses_bad_input():
    from perception.tracking import find_again

    base = _texture()
    uv = np.array([[150.0, 100.0]])
    with pytest.raises(ValueError, match="image"):
        find_again(base, base[:100], uv, uv)
    with pytest.raises(ValueError, match="uv0"):
        find_again(base, base, uv[0], uv[0])
    with pytest.raises(ValueError, match="guess_uv"):
        find_again(base, base, uv, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="warp"):
        find_again(base, base, uv, uv, warp=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="mask"):
        find_again(base, base, uv, uv, mask=np.zeros((5, 5), bool))
    uv1, found = find_again(base, base, np.zeros((0, 2)), np.zeros((0, 2)))
    assert uv1.shape == (0, 2) and not found.any()
