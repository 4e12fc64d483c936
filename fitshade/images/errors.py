"""`ImageError`, the one exception for every problem with an image file."""


class ImageError(ValueError):
    """A file could not be read or written; the message is one line naming the file."""


def image_error(name, problem) -> ImageError:
    """An `ImageError` reading `"{name}: {problem}"`, on one line.

    Library messages can span lines; the CLI prints the message as it is and its
    contract wants one line.
    """
    problem = " ".join(str(problem).split())
    return ImageError(f"{name}: {problem}")
