"""solver.worker: the solve entry point of a worker process (its reports and files)."""

from __future__ import annotations

import numpy as np

from solver.design import plane_wave_keyframe
from solver.editing import Region, edit_keyframe
from tests._procedural import grid


def test_worker_ships_provisional_results(tmp_path, capsys) -> None:
    import json

    from solver.worker import load_payload, main

    mesh = grid(n=10, size=2.0)
    key0 = plane_wave_keyframe(mesh, np.array([1.0, 0.0, 0.0]), wavelength=1.25, amplitude=1.0)
    key1 = edit_keyframe(mesh, key0, [Region(select_all=True, rotate_deg=90.0)]).key
    payload = dict(
        V=mesh.V, F=mesh.F, omega=np.stack([key0.omega, key1.omega]), amp=np.stack([key0.amp, key1.amp]),
        z=np.stack([key0.z, key1.z]), face_flag=np.zeros((1, mesh.nF), np.int8), has_flag=np.zeros(1, bool),
        n_frames=np.array(25), task=np.array("interpolate"),
    )
    outs = {}
    for prov in (False, True):
        src, out = tmp_path / f"in{prov}.npz", tmp_path / f"out{prov}.npz"
        np.savez(src, **payload, provisional=np.array(prov), provisional_interval=np.array(0.0))
        assert main([str(src), str(out)]) == 0
        msgs = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
        outs[prov] = (load_payload(str(out)), [m for m in msgs if m["type"] == "provisional"], msgs[-1])
    assert not outs[False][1] and outs[True][2]["type"] == "done"
    provs = outs[True][1]
    assert provs[0]["stage"] == "initial_guess" and "iterate" in {m["stage"] for m in provs}
    last = load_payload(provs[-1]["path"])
    assert last["z"].shape == (25, mesh.nV) and np.isfinite(last["z"]).all()
    assert np.array_equal(outs[True][0]["z"], outs[False][0]["z"])
