"""The virtual camera renders what its ground truth says: dot positions, exposure times,
timestamps, LED brightness, noise, and faults."""

import numpy as np
import pytest

from visemecap.simulators.virtual_camera import (
    Faults,
    Occlusion,
    SensorModel,
    SpeakerScene,
    TimingModel,
    VirtualCamera,
    default_sim_rig,
)


@pytest.fixture(scope="module")
def scene():
    return SpeakerScene(seed=1)


def clean_camera(scene, **timing):
    sensor = SensorModel(noise_sigma=0.0, shot_gain=0.0)
    return VirtualCamera(default_sim_rig()[0], scene, sensor, TimingModel(**timing), seed=2)


def test_dots_are_drawn_where_the_truth_says(scene):
    cam = clean_camera(scene)
    img, truth = cam.render(150)
    bg, _ = VirtualCamera(
        cam.camera,
        type(
            "Empty",
            (),
            {
                "markers_world": lambda self, t: np.full((len(t), 0, 3), np.nan),
                "beats_between": lambda self, a, b: np.zeros(0),
                "face_world": scene.face_world,
                "marker_names": [],
                "layout_world": np.zeros((0, 3)),
            },
        )(),
        cam.sensor,
        seed=2,
    ).render(150)
    signal = img.astype(float) - bg.astype(float)
    assert truth.visible.all()
    for x, y in truth.xy:
        xi, yi = int(round(x)), int(round(y))
        patch = np.clip(signal[yi - 5 : yi + 6, xi - 5 : xi + 6], 0, None)
        gy, gx = np.mgrid[yi - 5 : yi + 6, xi - 5 : xi + 6]
        c = np.array([(patch * gx).sum(), (patch * gy).sum()]) / patch.sum()
        # quantisation and motion along the exposure allow a few hundredths of a pixel
        assert np.linalg.norm(c - [x, y]) < 0.06


def test_exposure_times_and_timestamps(scene):
    cam = clean_camera(
        scene, fps=300.0, rate_ppm=500.0, latency_s=0.002, jitter_s=0.0, phase_s=0.001
    )
    _, t0 = cam.render(0)
    _, t9 = cam.render(900)
    period = (1 / 300) * (1 + 500e-6)
    assert t0.exposure_start_s == pytest.approx(0.001)
    assert t9.exposure_start_s - t0.exposure_start_s == pytest.approx(900 * period)
    assert t9.exposure_end_s - t9.exposure_start_s == pytest.approx(cam.sensor.exposure_s)
    mid = 0.5 * (t9.exposure_start_s + t9.exposure_end_s)
    assert t9.timestamp_ns == round((mid + 0.002) * 1e9)


def test_led_brightness_follows_the_lit_fraction_of_the_exposure(scene):
    cam = clean_camera(scene, phase_s=0.0)
    x, y, w, h = cam.led_roi
    beat = scene.beat_times_s[3]
    k = int(np.floor(beat / cam.period_s))  # exposure that contains the beat
    fracs, levels = [], []
    for i in (k - 1, k, k + 1):
        img, tr = cam.render(i)
        s, e = cam.exposure(i)
        expect = np.clip(min(e, beat + cam.led_flash_s) - max(s, beat), 0, None) / (e - s)
        assert tr.led_fraction == pytest.approx(expect)
        fracs.append(expect)
        levels.append(img[y + h // 2, x + w // 2])
    assert fracs[0] == 0.0 and fracs[2] == 1.0
    lo, hi = cam.sensor.led_off, cam.sensor.led_on
    for f, v in zip(fracs, levels):
        assert abs(v - (lo + f * (hi - lo))) <= 1.0


def test_read_noise_has_the_configured_sigma(scene):
    cam = VirtualCamera(default_sim_rig()[1], scene, SensorModel(noise_sigma=3.0), seed=5)
    img, _ = cam.render(10)
    patch = img[5:60, 420:505].astype(float)  # room background, no dots, no LED
    assert patch.std() == pytest.approx(3.0, rel=0.1)


def test_cameras_see_the_same_scene_and_the_same_seed_repeats(scene):
    rig = default_sim_rig()
    a = VirtualCamera(rig[0], scene, seed=3)
    b = VirtualCamera(rig[1], scene, seed=3)
    _, ta = a.render(40)
    _, tb = b.render(40)
    world = scene.markers_world(np.array([0.5 * (ta.exposure_start_s + ta.exposure_end_s)]))[0]
    np.testing.assert_allclose(ta.xy, rig[0].project(world), atol=1e-9)
    assert ta.visible.all() and tb.visible.all()  # the whole layout is in both images
    again = VirtualCamera(rig[0], scene, seed=3)
    assert np.array_equal(again.render(40)[0], a.render(40)[0])


def test_occlusions_hide_markers_over_their_interval(scene):
    cam = VirtualCamera(
        default_sim_rig()[0],
        scene,
        faults=Faults(occlusions=[Occlusion((2, 5), 0.1, 0.05)]),
        seed=1,
    )
    inside = int(0.12 / cam.period_s)
    _, tr = cam.render(inside)
    assert not tr.visible[[2, 5]].any() and tr.visible.sum() == len(tr.visible) - 2
    _, after = cam.render(int(0.2 / cam.period_s))
    assert after.visible.all()


def test_scene_beats_are_regular_and_motion_is_continuous(scene):
    beats = scene.beats_between(0.0, 20.0)
    np.testing.assert_allclose(np.diff(beats), 0.6, atol=1e-9)
    t = np.arange(0, 20, 1 / 300)
    m = scene.markers_world(t)
    step = np.linalg.norm(np.diff(m, axis=0), axis=2).max()
    assert step < 1.5  # mm per frame: no jumps between utterances
