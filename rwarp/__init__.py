"""rwarp: remote rendering with reflective warping.

The installed package has four parts, each a folder of the repository: ``rwarp.common``
(``common/``: formats, protocol, camera maths; imports nothing of the others),
``rwarp.server`` (``server/``: raytracer and render server) and ``rwarp.client``
(``client/``: warp, receiver, viewer), which stand side by side on ``rwarp.common``, and
``rwarp.harness`` (``harness/``: the latency-simulation harness, which runs both). The
``rwarp`` command (``rwarp.cli``) sits on top of all of them.
"""

from rwarp.common.version import package_version

__version__ = package_version()
