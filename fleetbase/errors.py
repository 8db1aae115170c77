"""The one base class for a user's mistake."""


class UserError(Exception):
    """A user's mistake: a bad command line, config, scenario, gains, rule or data file.

    The message names what was wrong and where (file and key). Command lines
    print it as one line and exit with ``exit_code`` (2); it never becomes a
    traceback. A bug in our own code is never a UserError.
    """

    exit_code = 2
