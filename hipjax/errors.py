"""The one exception type users see for bad input, with where it was found."""


class InputError(ValueError):
    """Bad input: names the file or frame, the row, the column and what is valid."""

    def __init__(self, message, *, source=None, row=None, column=None):
        where = []
        if source is not None:
            where.append(str(source))
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column '{column}'")
        self.source, self.row, self.column = source, row, column
        self.detail = message  # the message without where
        super().__init__(f"{', '.join(where)}: {message}" if where else message)
