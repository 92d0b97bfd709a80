"""Batch rendering on Dask (issue 17): ``mitvol.dask.render_many`` and ``mitvol render-many``
on a ``distributed.LocalCluster`` of two worker processes, one thread each. The truth is
the single-process render of the same scene, loaded afresh for every frame."""

import json
import os
import signal
import subprocess
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mitvol.dask import batch as batch_module  # noqa: E402
from mitvol.dask.batch import render_many, worker_state  # noqa: E402
from mitvol.dask.spec import load_spec, parse_spec  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
SCENE = os.path.join(ROOT, "scenes", "tf_three_colour.xml")
TF = "head.interior_medium.transfer_function"


def reference(job) -> np.ndarray:
    """The frame ``job`` describes, rendered here from a freshly loaded scene."""
    scene = mi.load_file(job.scene, **dict(job.defines))
    params = mi.traverse(scene)
    for key, value in job.params:
        current = params[key]
        params[key] = type(current)(list(value) if isinstance(value, tuple) else value)
    params.update()
    sensor = scene.sensors()[0]
    if job.camera is not None:
        # The camera's matrix as the job defines it (checked against Mitsuba's own
        # look_at and rotate in test_cameras_are_mitsubas_look_at_and_rotation)
        sp = mi.traverse(sensor)
        original = np.array(sp["to_world"].matrix, np.float64).reshape(4, 4)
        matrix = job.camera.matrix(original)
        sp["to_world"] = mi.Transform4f(matrix.astype(np.float32))
        if job.camera.fov is not None:
            sp["x_fov"] = job.camera.fov
        sp.update()
    image = mi.render(scene, sensor=sensor, spp=job.spp or 0, seed=job.seed)
    return np.array(image)


def test_cameras_are_mitsubas_look_at_and_rotation():
    from mitvol.dask.spec import Camera
    o, t, u = (0.5, -4.0, 2.0), (0.0, 0.0, 0.1), (0.0, 0.3, 1.0)
    want = np.array(mi.ScalarTransform4d().look_at(origin=o, target=t, up=u).matrix, np.float64)
    np.testing.assert_allclose(Camera("look_at", origin=o, target=t, up=u).matrix(None), want, atol=1e-12)
    original = want
    for axis, center, degrees in (((0, 0, 1), (0, 0, 0), 30.0), ((1, 2, 0.5), (0.3, -1, 2), -135.0)):
        unit = list(np.array(axis) / np.linalg.norm(axis))     # Mitsuba's rotate does not normalise
        rot = mi.ScalarTransform4d().translate(center).rotate(unit, degrees).translate([-c for c in center])
        got = Camera("orbit", degrees=degrees, axis=axis, center=center).matrix(original)
        np.testing.assert_allclose(got, np.array(rot.matrix) @ original, atol=1e-12)


def read(path) -> np.ndarray:
    return np.array(mi.Bitmap(str(path)))


SPEC = {
    "scene": SCENE,
    "defines": {"res": 16},
    "jobs": [
        {"name": "own"},
        {"name": "mid", "params": {f"{TF}.mid_position": 0.35, "head.interior_medium.scale": 5.0}},
        {"name": "colour", "params": {f"{TF}.high": [0.1, 0.9, 0.2]}},
        {"name": "step", "params": {"integrator.step_size": 0.02}},
        {"name": "looked", "camera": {"origin": [0.5, -4.0, 2.0], "target": [0, 0, 0.1], "up": [0, 0, 1],
                                      "fov": 28}},
        {"name": "matrix", "camera": {"to_world": [[1, 0, 0, 0], [0, 0, 1, -4], [0, -1, 0, 0], [0, 0, 0, 1]]}},
        {"name": "seeded", "params": {"integrator.jitter": True}, "seed": 7, "spp": 2},
        {"name": "again"},
    ],
}


def test_frames_equal_single_process_renders_and_no_kernel_after_the_first(client, tmp_path):
    batch = parse_spec(SPEC, ROOT, "test")
    report = render_many(batch.jobs, client, tmp_path, progress=False)
    assert sorted(report.written) == sorted(j.output for j in batch.jobs) and report.skipped == []
    for job in batch.jobs:
        got = read(tmp_path / job.output)
        want = reference(job)
        if job.spp in (None, 1):             # one sample per pixel: no order of accumulation
            assert np.array_equal(got, want), job.name
        else:
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7, err_msg=job.name)
    # After a worker's first job on this scene with one sample per pixel and its first with
    # several, mi.render launched only kernels it had launched
    results = report.results.values()
    firsts = [r for r in results if r.first]
    assert 1 <= len(firsts) <= 2 and len({r.worker for r in firsts}) == len(firsts)
    assert all(r.first_sampling for r in firsts)
    assert sum(r.first_sampling for r in results) <= 2 * len(firsts)      # each worker: both samplings at most
    assert all(r.new_render_kernels == 0 for r in results if not r.first_sampling), \
        [(r.name, r.new_render_kernels) for r in results]
    assert all(r.new_render_kernels > 0 for r in firsts)
    # Dr.Jit's thread count on each worker: its share of this host's cores
    states = client.run(worker_state)
    share = max(1, (os.cpu_count() or 1) // 2)
    assert all(s["threads"] == share and s["variant"] == "llvm_ad_rgb" for s in states.values()), states


def test_one_worker_renders_job_after_job_with_no_new_kernel(client):
    """The kernel history inside one worker: its first job traces the render; after it
    a camera move, a transfer-function edit, a step change, a return to the scene's own
    values trace nothing; the medium's update after a transfer-function or scale edit
    runs one small kernel of its own the first time only."""
    address = sorted(client.scheduler_info()["workers"])[0]
    spec = {"scene": SCENE, "defines": {"res": 12}, "jobs": [
        {"name": "k0"},
        {"name": "k1", "camera": {"orbit": 40}},
        {"name": "k2", "params": {f"{TF}.mid_position": 0.3, f"{TF}.low": [0.3, 0.1, 0.1]}},
        {"name": "k3", "params": {"integrator.step_size": 0.03}, "camera": {"origin": [3, 3, 1],
                                                                         "target": [0, 0, 0], "up": [0, 0, 1]}},
        {"name": "k4", "params": {"head.interior_medium.scale": 6.0}},
        {"name": "k5", "params": {"head.interior_medium.scale": 2.5, f"{TF}.mid_position": 0.6}},
        {"name": "k6"},
        {"name": "k7", "params": {f"{TF}.mid_position": 0.7, f"{TF}.low": [0.1, 0.3, 0.1]}}]}
    jobs = parse_spec(spec, ROOT, "t").jobs
    out = [client.submit(batch_module.render_job, j, workers=[address], pure=False).result() for j in jobs]
    assert {r.worker for r in out} == {address}
    counts = {r.name: (r.new_kernels, r.new_render_kernels) for r in out}
    assert all(counts[f"k{i}"][1] == 0 for i in range(1, 8)), counts
    assert all(counts[f"k{i}"][0] == 0 for i in (1, 3, 5, 6, 7)), counts
    assert counts["k2"][0] <= 1 and counts["k4"][0] <= 1, counts     # the medium's update, once
    for job, r in zip(jobs, out):
        assert np.array_equal(r.pixels, reference(job)), job.name


def test_a_rerun_renders_only_the_missing_frames(client, tmp_path):
    spec = dict(SPEC, jobs=SPEC["jobs"][:4])
    batch = parse_spec(spec, ROOT, "test")
    first = render_many(batch.jobs, client, tmp_path, progress=False)
    assert len(first.written) == 4
    kept = {name: os.stat(tmp_path / name) for name in ("own.exr", "step.exr")}
    os.unlink(tmp_path / "mid.exr")
    os.unlink(tmp_path / "colour.exr")
    second = render_many(batch.jobs, client, tmp_path, progress=False)
    assert sorted(second.written) == ["colour.exr", "mid.exr"]
    assert sorted(second.skipped) == ["own.exr", "step.exr"]
    for name, st in kept.items():             # untouched: not rewritten
        now = os.stat(tmp_path / name)
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    for job in batch.jobs:
        assert np.array_equal(read(tmp_path / job.output), reference(job))
    third = render_many(batch.jobs, client, tmp_path, progress=False)
    assert third.written == [] and len(third.skipped) == 4
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")]      # no temporary left


def test_a_worker_killed_mid_batch_loses_no_frame_and_writes_none_twice(client, tmp_path, monkeypatch):
    client.wait_for_workers(2, timeout=60)
    jobs = [{"name": f"orbit_{i}", "camera": {"orbit": 15.0 * i}} for i in range(10)]
    batch = parse_spec({"scene": SCENE, "defines": {"res": 24}, "jobs": jobs}, ROOT, "t")
    writes = []
    real_write = batch_module.write_image_atomic
    monkeypatch.setattr(batch_module, "write_image_atomic",
                        lambda bitmap, path: (writes.append(os.path.basename(path)), real_write(bitmap, path)))
    pids = client.run(os.getpid)
    killed = {}

    def on_frame(job, result, path):
        if killed:
            return
        # The other worker: still busy with its first job (loading the scene, compiling)
        victims = [a for a in pids if a != result.worker] + [result.worker]
        processing = client.processing()
        victim = next((a for a in victims if processing.get(a)), victims[0])
        killed.update(address=victim, pid=pids[victim], tasks=list(processing.get(victim, ())))
        os.kill(pids[victim], signal.SIGKILL)

    report = render_many(batch.jobs, client, tmp_path, progress=False, on_frame=on_frame)
    assert killed and killed["tasks"], "the killed worker held no task: the test did not test"
    assert sorted(writes) == sorted(j.output for j in batch.jobs)          # each frame once
    assert sorted(report.written) == sorted(writes)
    lost = {k.split("-")[2] for k in killed["tasks"]}                      # job names it held
    assert all(report.results[f"{name}.exr"].pid != killed["pid"] for name in lost)
    for job in batch.jobs:
        assert np.array_equal(read(tmp_path / job.output), reference(job)), job.name
    client.wait_for_workers(2, timeout=60)                                  # the nanny restarted it


def test_a_job_the_scene_cannot_take_is_refused_in_one_line(client, tmp_path):
    batch = parse_spec({"scene": SCENE, "defines": {"res": 8},
                        "jobs": [{"name": "ok"}, {"name": "typo", "params": {f"{TF}.mid_positon": 0.2}}]},
                       ROOT, "t")
    with pytest.raises(ValueError) as e:
        render_many(batch.jobs, client, tmp_path, progress=False)
    message = str(e.value)
    assert "\n" not in message and "job 'typo'" in message and "mid_positon" in message
    assert f"{TF}.mid_position" in message                                 # the key it meant
    batch = parse_spec({"scene": SCENE, "defines": {"res": 8},
                        "jobs": [{"name": "kind", "params": {f"{TF}.low": [1, 2]}}]}, ROOT, "t")
    with pytest.raises(ValueError, match=r"job 'kind': parameter .*low.* is invalid"):
        render_many(batch.jobs, client, tmp_path, progress=False)


@pytest.mark.parametrize("spec, message", [
    ({"scene": SCENE, "jobs": [{"name": "a"}], "jbos": []}, "unknown key 'jbos'"),
    ({"jobs": [{"name": "a"}]}, "jobs[0] has no scene"),
    ({"scene": "missing.xml", "jobs": [{}]}, "scene = \"missing.xml\" is invalid"),
    ({"scene": SCENE, "jobs": [{"name": "a"}, {"name": "a"}]}, "two frames are named 'a'"),
    ({"scene": SCENE, "jobs": [{"name": "../escape"}]}, "jobs[0].name"),
    ({"scene": SCENE, "format": "tiff", "jobs": [{}]}, "format = \"tiff\" is invalid"),
    ({"scene": SCENE, "jobs": [{"camera": {"origin": [0, 0, 1], "target": [0, 0, 1], "up": [0, 0, 1]}}]},
     "jobs[0].camera.target"),
    ({"scene": SCENE, "jobs": [{"camera": {"origin": [0, 0, 4], "target": [0, 0, 0], "up": [0, 0, 1]}}]},
     "jobs[0].camera.up"),
    ({"scene": SCENE, "jobs": [{"camera": {"origin": [0, 0, 4]}}]}, "without target, up"),
    ({"scene": SCENE, "jobs": [{"camera": {"orbit": 10, "to_world": [[1]]}}]}, "jobs[0].camera = "),
    ({"scene": SCENE, "jobs": [{"params": {"integrator.step_size": "small"}}]}, "params.integrator.step_size"),
    ({"scene": SCENE, "jobs": [{"spp": 0}]}, "jobs[0].spp = 0"),
    ({"scene": SCENE, "turntable": {"frames": 0}}, "turntable.frames = 0"),
    ({"scene": SCENE, "turntable": {"frames": 3, "video": "t.avi"}}, "turntable.video"),
    ({"scene": SCENE, "path": {"frames": 4, "keys": [{"orbit": 3}, {"orbit": 4}]}}, "look-at cameras"),
    ({"scene": SCENE}, "no frames"),
])
def test_bad_specs_are_refused_in_one_line(spec, message):
    with pytest.raises(ValueError) as e:
        parse_spec(spec, ROOT, "bad.json")
    text = str(e.value)
    assert "\n" not in text and text.startswith("spec bad.json: ") and message in text, text


def test_toml_and_json_specs_read_the_same(tmp_path):
    (tmp_path / "s.toml").write_text(
        f'scene = "{SCENE}"\ndefines = {{ res = 16 }}\nformat = "png"\n'
        f'[[jobs]]\nname = "a"\nparams = {{ "{TF}.mid_position" = 0.4 }}\n'
        '[path]\nframes = 3\nkeys = [ { origin = [3, 0, 1], target = [0, 0, 0], up = [0, 0, 1] },\n'
        '         { origin = [0, 3, 1], target = [0, 0, 0], up = [0, 0, 1], fov = 20 } ]\n')
    (tmp_path / "s.json").write_text(json.dumps({
        "scene": SCENE, "defines": {"res": 16}, "format": "png",
        "jobs": [{"name": "a", "params": {f"{TF}.mid_position": 0.4}}],
        "path": {"frames": 3, "keys": [{"origin": [3, 0, 1], "target": [0, 0, 0], "up": [0, 0, 1]},
                                       {"origin": [0, 3, 1], "target": [0, 0, 0], "up": [0, 0, 1], "fov": 20}]}}))
    a, b = load_spec(tmp_path / "s.toml"), load_spec(tmp_path / "s.json")
    assert a.jobs == b.jobs and [j.output for j in a.jobs] == ["a.png", "path_0000.png", "path_0001.png",
                                                               "path_0002.png"]
    middle = a.jobs[2].camera                   # halfway along the two keys
    assert np.allclose(middle.origin, [1.5, 1.5, 1.0]) and middle.fov is None or middle.fov == pytest.approx(20)
    assert a.jobs[3].camera.fov == pytest.approx(20)
    (tmp_path / "broken.toml").write_text("scene = \n")
    with pytest.raises(ValueError, match=r"^spec .*broken.toml: not valid TOML"):
        load_spec(tmp_path / "broken.toml")


def _mitvol(*args):
    return subprocess.run([sys.executable, "-m", "mitvol.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_the_command_renders_a_turntable_and_its_videos(client, tmp_path):
    spec = tmp_path / "turn.json"
    spec.write_text(json.dumps({"scene": SCENE, "defines": {"res": 16}, "format": "png",
                                "turntable": {"frames": 2, "video": "turn.mp4", "fps": 6},
                                "path": {"frames": 3, "video": "path.gif", "fps": 5,
                                         "keys": [{"origin": [3, -3, 1], "target": [0, 0, 0], "up": [0, 0, 1]},
                                                  {"origin": [3, 3, 1], "target": [0, 0, 0], "up": [0, 0, 1]}]}}))
    out = tmp_path / "frames"
    run = _mitvol("render-many", str(spec), "--scheduler", client.scheduler.address, "-o", str(out),
                  "--turntable", "4")
    assert run.returncode == 0, run.stderr
    assert "7 frame(s) rendered, 0 already" in run.stdout and "turn.mp4" in run.stdout
    batch = load_spec(spec, turntable=4)
    for job in batch.jobs:
        got = read(out / job.output).astype(np.int16)
        want = np.array(mi.Bitmap(reference(job)).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8,
                                                          srgb_gamma=True)).astype(np.int16)
        assert np.abs(got - want).max() <= 1, job.name          # 8-bit rounding of equal frames
    import imageio_ffmpeg
    for name, frames in (("turn.mp4", 4), ("path.gif", 3)):
        reader = imageio_ffmpeg.read_frames(str(out / name))
        meta = next(reader)
        assert tuple(meta["size"]) == (16, 16), (name, meta)
        assert sum(1 for _ in reader) == frames, name
    again = _mitvol("render-many", str(spec), "--scheduler", client.scheduler.address, "-o", str(out),
                    "--turntable", "4")
    assert again.returncode == 0 and "0 frame(s) rendered, 7 already" in again.stdout, again.stderr


@pytest.mark.parametrize("args, message, status", [
    (["--scheduler", "bogus"], "--scheduler 'bogus' is invalid", 2),
    (["--scheduler", "local:0"], "--scheduler 'local:0' is invalid", 2),
    (["--turntable", "0"], "--turntable 0 is invalid", 2),
    (["--scheduler", "tcp://127.0.0.1:1"], "cannot connect", 1),
])
def test_the_command_refuses_bad_arguments_in_one_line(args, message, status, tmp_path):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"scene": SCENE, "jobs": [{"name": "a"}]}))
    run = _mitvol("render-many", str(spec), "-o", str(tmp_path / "out"), *args)
    assert run.returncode == status, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mitvol: ") and message in lines[0], run.stderr


def test_the_command_refuses_a_bad_spec_and_imports_no_dask_for_others(tmp_path):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"scene": SCENE, "jobs": [{"camera": {"fov": 30}}]}))
    run = _mitvol("render-many", str(spec), "-o", str(tmp_path / "out"))
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1 and "jobs[0].camera" in run.stderr
    assert not (tmp_path / "out").exists()
    probe = subprocess.run([sys.executable, "-c", "import sys, mitvol.cli; mitvol.cli.build_parser(); "
                            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))"],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert probe.returncode == 0 and probe.stdout.strip() == "[]", probe.stdout + probe.stderr
