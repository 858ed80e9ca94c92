"""The user-error type and the exit statuses every command and node uses."""

EXIT_OK = 0
EXIT_FAILED = 1  # a node could not go on (a peer left, a timeout)
EXIT_USAGE = 2  # bad input: a flag, a scenario, a path; one line on stderr
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports it
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE


class UserError(Exception):
    """Bad input from the user (a path, a flag, a trace): str() is the whole message."""
