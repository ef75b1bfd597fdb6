"""CWF core: Complex Wrinkle Field Evolution (Chen et al. 2023) in numpy/scipy/libigl.

No bpy here: arrays in, arrays out.  The public API (shapes in each docstring)::

    mesh = TriMesh(V, F)                                   # (nV,3) float, (nF,3) int
    key0 = plane_wave_keyframe(mesh, direction, wavelength, amplitude)
    edit = edit_keyframe(mesh, key0, [Region(face_id=532, radius=7, dilation=3, rotate_deg=90)])
    frames = interpolate(mesh, key0, edit.key, 51, None if edit.is_global else edit.face_flag)
    out = resample(frames, 200)                            # any number of output frames
    up = Upsampler(mesh.V, mesh.F, levels=3)
    surf = up.frame(out.omega[k], out.z[k]).displaced(1.0)  # (nV', 3) wrinkled positions
"""

from .design import direction_field_keyframe, plane_wave_keyframe, smooth_direction_field
from .editing import EditResult, Region, edit_keyframe
from .interpolate import GuideFrames, frame_diagnostics, interpolate, resample, singularity_count
from .io import load_example
from .keyframe import Keyframe
from .mesh import TriMesh
from .newton import SolveCancelled
from .upsample import UpsampledFrame, Upsampler

__all__ = [
    "EditResult",
    "GuideFrames",
    "Keyframe",
    "Region",
    "SolveCancelled",
    "TriMesh",
    "UpsampledFrame",
    "Upsampler",
    "direction_field_keyframe",
    "edit_keyframe",
    "frame_diagnostics",
    "interpolate",
    "load_example",
    "plane_wave_keyframe",
    "resample",
    "singularity_count",
    "smooth_direction_field",
]
