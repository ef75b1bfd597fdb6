"""The bpy-free pipeline between the solver and Blender data: formats, bake core, workers.

Plain numpy/scipy (and ``solver``) only, never ``bpy`` (``tests/test_package_layout.py`` proves
it), so every module here runs in a plain Python, a worker process or a render-farm job:

- ``errors``: the user-facing error hierarchy (``CWFError`` and its subclasses);
- ``pc2``: PC2 point-cache files (atomic writer, reader);
- ``timeline``: solved keyframe pairs -> one coarse ``(omega, z)`` per scene frame;
- ``fine_positions``: coarse frames -> upsampled, displaced fine positions, streamed to PC2;
- ``bake_pool``: worker processes for the fine positions of a static base;
- ``solve_jobs``: the solve in a worker process or thread, with progress and cancel;
- ``guards``: SIGTERM/SIGINT as exceptions during a job, the lost-worker error;
- ``chunks``: bakes in frame chunks and solves per keyframe pair, for render farms (job folders);
- ``farm_cli``: the farm commands of ``cwf_cli.py`` (``bake-chunk``, ``solve-pair``, ...);
- ``dask_engine``: chunks and pairs as tasks on a Dask cluster (``dask`` imported only then).
"""
