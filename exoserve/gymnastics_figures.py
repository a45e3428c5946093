"""Moved to :mod:`exoserve.experiments.gymnastics_figures`
(the package in layers, docs/architecture.md): this name
is that module, re-exported for one version; import the new path."""

import sys

from exoserve.experiments import gymnastics_figures as _moved

sys.modules[__name__] = _moved
