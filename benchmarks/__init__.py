"""mitvol's benchmarks, one folder per suite (see ``benchmarks/README.md``).

``common`` (the machine, the render timer, the report's assembly) serves the suites
``accuracy`` (speed against error, scaling), ``peer`` (against VTK, sparse volumes)
and ``viewer`` (the viewer's frame time). Entry scripts are run by path,
``python benchmarks/<suite>/<script>.py``: each puts the repository root on
``sys.path`` in its first lines, and every module imports the others absolutely,
as the package they are (``from benchmarks.common.timing import time_render``).
``python -m benchmarks.<suite>.<script>`` from the repository root works the same.
"""
