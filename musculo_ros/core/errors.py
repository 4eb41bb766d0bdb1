"""The one error type for bad input, naming the parameter it concerns."""


class InvalidParameter(ValueError):
    """
    A parameter value that the model, the theory or a node cannot accept.

    ``str(error)`` is one line, ``"<parameter>: <reason>"``, so a command line
    tool or a node can print it as it is.
    """

    def __init__(self, parameter: str, reason: str) -> None:
        self.parameter = parameter
        self.reason = reason
        super().__init__(f'{parameter}: {reason}')
