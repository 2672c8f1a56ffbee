"""The errors a user can cause with bad input; the command line reports them without a traceback."""

from natproj_core.lanelet import MapError
from natproj_core.levelx import RecordingError
from natproj_core.tableio import TableError

USER_ERRORS: tuple[type[Exception], ...] = (MapError, RecordingError, TableError, FileNotFoundError, ValueError)
