"""The one exception type for bad user input, shared by every layer of the project.

The command line turns it into ``dldrl: error: <message>`` and exit status 2, so its
message must name what was wrong and where: the file, the instance, the field.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input. The message names the instance (or file) and the field."""
