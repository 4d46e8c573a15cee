"""The node library's math. ``compiled`` comes first: it picks numba's threading layer, which
must happen before any module's parallel kernel starts numba's threads."""
from . import compiled  # noqa: F401
