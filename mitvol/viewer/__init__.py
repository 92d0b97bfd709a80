"""mitvol's interactive viewer: a local web page that re-renders the scene as the
camera, the marching parameters and the transfer function change.

From the command line::

    mitvol view scenes/heterogeneous_box.xml

From a script::

    import mitvol.viewer
    viewer = mitvol.viewer.serve("scenes/heterogeneous_box.xml", block=False)
    print(viewer.url)        # open it in a browser: http://127.0.0.1:PORT/?token=...
    ...
    viewer.stop()

The server answers API requests only with this session's token (in the URL it
prints; scripts send it as the ``X-Mitvol-Token`` header) and refuses
state-changing requests from another page's ``Origin``.

In a notebook, ``mitvol.show(scene_or_file)`` shows the same viewer inline over
Jupyter's comm channel (:mod:`.widget`).

Modules: :mod:`.server` (the Flask application and :class:`Viewer`), :mod:`.widget`
(the notebook widget and its ``View``), :mod:`.api` (the requests both answer),
:mod:`.render` (the render worker: newest request wins), :mod:`.refine` (progressive
refinement: levels and the frame-time controller), :mod:`.state` (validation and the
state file), :mod:`.scenexml` (saving the scene as XML), :mod:`.camera`,
:mod:`.transfer` (the transfer function's part of the state), :mod:`.presets` (the
presets menu), :mod:`.modes` (raymarch's mode and cuts in the state), :mod:`.assets` (the
front end as one module for the widget), ``static/`` (the front end: ``viewer.js``
and what it imports; ``page.js`` over HTTP, ``widget.js`` over the comm channel).
"""

from __future__ import annotations


def serve(scene_path: str, **kwargs):
    """Serve the viewer for ``scene_path``; see :func:`mitvol.viewer.server.serve`."""
    from .server import serve as _serve     # Flask is imported only when a viewer starts
    return _serve(scene_path, **kwargs)
