"""User-facing errors: the CLI prints the message on one line and exits with code 2."""


class NircError(Exception):
    """An error caused by the user's input (file, flag, value). Never a bug in nirc.

    Messages name the object (file, node, population), the quantity, its value and the limit.
    """


class DesignRuleError(NircError):
    """One or more design-rule violations, all collected; ``violations`` holds each message."""

    def __init__(self, violations: list[str]):
        self.violations = list(violations)
        super().__init__("\n  ".join([f"{len(self.violations)} design-rule violation(s):", *self.violations]))
