"""The exceptions of the package (raised by the C++ core and by the Python layer alike)."""


class InputError(ValueError):
    """Bad input, with the message the CLI prints (``perron: error: FILE:LINE: message``).

    ``message`` is the CLI's text after ``FILE:LINE:``; ``file`` and ``line`` say where, when
    the input came from a file (a scenario, a [graph] edges file), else they are None.
    ``str(e)`` is ``FILE:LINE: message`` (as much of it as is known).
    """

    def __init__(self, message, file=None, line=None):
        super().__init__(message, file, line)
        self.message = message
        self.file = file
        self.line = line

    def __str__(self):
        where = ""
        if self.file:
            where = f"{self.file}:{self.line}: " if self.line else f"{self.file}: "
        return where + self.message


class RunFailure(RuntimeError):
    """A computation the call needs did not succeed (the CLI's exit status 1)."""

    def __init__(self, message, file=None):
        super().__init__(message, file)
        self.message = message
        self.file = file

    def __str__(self):
        return f"{self.file}: {self.message}" if self.file else self.message
