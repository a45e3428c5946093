"""Moved to :mod:`exoserve.model.urdf_builder`
(the package in layers, docs/architecture.md): this name
is that module, re-exported for one version; import the new path."""

import sys

from exoserve.model import urdf_builder as _moved

if __name__ == "__main__":
    _moved.main()
else:
    sys.modules[__name__] = _moved
