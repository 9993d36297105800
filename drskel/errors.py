"""drskel's own error type for bad input.

:class:`InputError` is what every stage raises for a file, an argument or a configuration it cannot use; its
message names the thing, what was expected, what came and the fix. The command lines turn it into one line on
stderr and exit code 2. Any other exception is a bug in drskel and keeps its traceback (exit 1).
"""


class InputError(ValueError):
    """A file, argument or configuration drskel cannot use; the message says why and what to do."""
