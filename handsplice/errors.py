"""One error family for everything the caller got wrong, so the CLI (exit 2) and the API (4xx)
can tell bad input from a bug without matching on message text."""


class HandspliceError(Exception):
    """Bad input. `code` is machine-readable (stable, snake_case); the message says where and why."""

    code = "bad_input"

    def __init__(self, message: str, *, code: str | None = None, where: str | None = None):
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code
        self.where = where

    def __str__(self) -> str:
        return f"{self.where}: {self.message}" if self.where else self.message


class BVHError(HandspliceError):
    """Malformed BVH. `where` is 'source:line'."""

    code = "bvh_invalid"

    def __init__(self, message: str, *, source: str = "<bvh>", line: int | None = None):
        self.source = source
        self.line = line
        where = f"{source}:{line}" if line is not None else source
        super().__init__(message, where=where)


class JointRoleError(HandspliceError):
    """Forearm / hand / finger joints could not be identified."""

    code = "joint_roles_not_found"


class ConstraintError(HandspliceError):
    """A user constraint is out of range, crossing another, or makes the band infeasible."""

    code = "constraint_invalid"


class OptionsError(HandspliceError):
    code = "options_invalid"


class LimitExceeded(HandspliceError):
    """The input asks for more work than this deployment allows (handsplice/limits.py). The
    message names the limit, the value and the environment variable that raises it."""

    code = "limit_exceeded"

    def __init__(self, message: str, *, limit: str, value: float, maximum: float, env: str,
                 where: str | None = None):
        super().__init__(message, where=where)
        self.limit, self.value, self.maximum, self.env = limit, value, maximum, env


class FormatError(HandspliceError):
    """A file that is not a motion format handsplice reads, or one it cannot read (where and why)."""

    code = "format_invalid"


class TakeError(HandspliceError):
    """A file with several takes and no (or no matching) choice; the message lists the takes."""

    code = "take_required"


class ArmatureError(HandspliceError):
    """An FBX with several skeletons that the take does not tell apart, or no (single) match for
    the armature asked for; the message lists the armatures."""

    code = "armature_required"
