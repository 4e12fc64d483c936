"""The `fitshade` command line: the only place where strings become objects.

Arguments are parsed and every input is checked before JAX is imported, so bad
usage fails in a fraction of a second and `--help` is instant. Every error is one
line on stderr, `fitshade: <file or flag>: <problem>`, with exit status 2; a fit that
ran but did not converge (or whose exponent the image does not determine) gives 3.
`main(argv)` returns the status instead of exiting, so tests can call it in-process.

Modules, one job each: `arguments` (argument types), `parser` (options and help),
`errors` (one-line errors, exit codes), `jax_setup` (JAX and its caches),
`inputs` (files, folders and lists of them), `pipeline` (images read in threads,
handed on in order), `prepare` (an image read and made ready to fit), `reduce`
(photo-sized images binned), `fit`, `render`, `convert`, `demo`
(the commands), `records` (JSON records and the text summary), `output` (stdout
and atomic files), `interrupts` (SIGINT and SIGTERM: keep what is finished),
`progress` (the progress bar).
"""

import os
import sys

from . import arguments
from .errors import (
    EXIT_BROKEN_PIPE,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    EXIT_USAGE,
    ExitRequest,
    Failure,
    Interrupted,
    exception_text,
    report,
)
from .output import silence_stdout

__all__ = ["main"]


def main(argv=None) -> int:
    """Run the command line; returns the exit status (0, 2 or 3; 130 or 143 when
    interrupted, 141 when stdout's reader went away, 1 for a bug)."""
    from_command_line = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    _fill_closed_descriptors()
    status = _status(argv)
    try:
        if sys.stdout is not None:
            sys.stdout.flush()
    except BrokenPipeError:
        silence_stdout()
    except (OSError, ValueError) as exc:
        silence_stdout()
        report(f"stdout: cannot write ({getattr(exc, 'strerror', None) or exc})")
        status = EXIT_USAGE if status in (0, 3) else status
    if from_command_line and status in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        # What was finished is written; the fit still running in native code is
        # not waited for.
        os._exit(status)
    return status


def _status(argv) -> int:
    try:
        try:
            return _main(argv)
        except ExitRequest as done:
            return done.status
        except Failure as failure:
            report(str(failure))
            return EXIT_USAGE
        except KeyboardInterrupt:
            report("interrupted")
            return EXIT_INTERRUPTED
        except Interrupted as signal:
            report("interrupted")
            return signal.status
        except BrokenPipeError:
            # The reader went away (`| head`); nothing more to say to it.
            silence_stdout()
            return EXIT_BROKEN_PIPE
    except Exception as exc:  # a bug, not a user's mistake: still one line
        if os.environ.get("FITSHADE_DEBUG"):
            raise
        report(f"internal error: {type(exc).__name__}: {exception_text(exc)} "
               "(FITSHADE_DEBUG=1 shows the traceback)")
        return EXIT_INTERNAL


def _fill_closed_descriptors() -> None:
    """Open /dev/null on a closed descriptor 0, 1 or 2 (`fitshade ... >&-`), so
    that no file the command opens takes its number and gets written as stdout
    or stderr. Python has already set `sys.stdout` (or stdin, stderr) to None,
    which is how the command sees that stdout is closed."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            try:
                opened = os.open(os.devnull, os.O_RDWR)
            except OSError:
                return
            if opened != fd:
                os.dup2(opened, fd)
                os.close(opened)


def _main(argv) -> int:
    from .parser import bench_module, build_parser

    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(bench=command == "bench")
    if not argv or command is None and not any(
        a in ("-h", "--help", "--version") for a in argv
    ):
        raise Failure("", "no command given (choose from demo, render, fit, "
                      "convert, bench; see fitshade --help)")
    argv = arguments.join_negative_values(argv, parser.value_options)
    argv, originals = arguments.shield_dash_files(argv, parser.options,
                                                  parser.value_options)
    try:
        args = parser.parse_args(argv)
    except Failure as failure:
        if str(failure) != "IMAGE: is required":
            raise
        raise _unknown_option(argv, parser) or failure from None
    if args.command == "bench":
        from .jax_setup import configure_jax

        configure_jax(no_cache=False)
        return int(bench_module().run(args))
    if args.command == "render":
        from .render import render_command

        return render_command(args)
    if args.command == "fit":
        from .fit import fit_command

        args.images = [originals.get(name, name) for name in args.images]
        return fit_command(args)
    if args.command == "convert":
        from .convert import convert_command

        return convert_command(args)
    from .demo import demo_command

    return demo_command(args)


def _unknown_option(argv, parser) -> Failure | None:
    """For `fit -y.png` argparse says that IMAGE is required; the first token that
    looks like an option but is none (nor an existing file) is the better report."""
    for token in argv:
        if token == "--":
            return None
        name = token.split("=", 1)[0]
        if token.startswith("-") and len(token) > 1 and name not in parser.options \
                and not arguments.looks_negative(token):
            return Failure(token, "unknown option (see --help; put a file whose "
                           "name starts with '-' after --)")
    return None

