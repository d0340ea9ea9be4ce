"""The errors of reading and writing bags: each message names the file."""


class BagError(Exception):
    """A bag that cannot be read or written; the message names the file."""


class TruncatedBagError(BagError):
    """An MCAP file without its summary and footer: a recording that was killed or cut."""


class BagExistsError(BagError):
    """The output bag exists and overwriting was not asked for."""


class DamagedBagError(BagError):
    """A file with a damaged chunk, data section or summary; the message names the file and where."""


class BagWriteError(BagError):
    """A write failed (disk full, I/O error): the bag was closed with what was written before."""

