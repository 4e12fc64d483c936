"""`fitshade fit`: read the images, fit each, print and write the records.

Images of one scene (the same size, with the sphere and the light given) go to
`fitshade.fit_batch` together, which vmaps them in its own groups under one
compilation; the batched result comes to the host once and is sliced there. Other
images (a sphere or light to find, a model to choose) are fitted one by one. A bad
file, one too large or one that runs out of memory is that file's error (exit
status 2), reported in one line; the others are still fitted, and `-o` gets
exactly this run's records.
"""

import json
import sys
import time

from . import progress
from .errors import (
    EXIT_BROKEN_PIPE,
    EXIT_OK,
    EXIT_UNCONVERGED,
    EXIT_USAGE,
    Failure,
    exception_text,
    report,
)
from .jax_setup import configure_jax
from .output import Stdout, check_not_an_input, check_output, write_text_atomic
from .prepare import PreparedImage, prepare_image
from .progress import Progress
from .records import fit_record, fitted, summary

# Images of one scene are read before they are fitted together; past this many
# bytes of pixels the images read so far are fitted, to bound the memory held.
BATCH_BYTES = 2**30


class _Run:
    """One `fit` command's state: the records so far, the failures, the output."""

    def __init__(self, args):
        self.args = args
        self.stdout = Stdout()
        self.progress = Progress(len(args.images), progress.wanted(
            args.json, sys.stdout.isatty(), sys.stderr.isatty()))
        self.records: list[dict] = []
        self.bad = 0
        self.context = None  # the JAX objects, made when the first image is ready

    @property
    def finished(self) -> bool:
        """Nothing more to do for anyone: stdout's reader left and there is no -o."""
        return self.stdout.broken and self.args.output is None

    def fail(self, message: str) -> None:
        self.progress.clear()
        report(message)
        self.bad += 1
        self.progress.advance()

    def emit(self, record: dict) -> None:
        self.progress.clear()
        self.records.append(record)
        self.stdout.line(json.dumps(record) if self.args.json else summary(record))
        self.progress.advance()

    def fit_context(self) -> dict:
        if self.context is None:
            self.context = _fit_context(self.args)
        return self.context

    def status(self) -> int:
        if self.stdout.broken:
            return EXIT_BROKEN_PIPE
        if self.bad:
            return EXIT_USAGE
        return EXIT_OK if all(fitted(r) for r in self.records) else EXIT_UNCONVERGED


def fit_command(args) -> int:
    if args.output is not None:
        check_output(args.output, "-o")
        check_not_an_input(args.output, args.images, "-o")
    run = _Run(args)
    if batchable(args):
        _fit_scenes(run)
    else:
        _fit_one_by_one(run)
    run.progress.clear()
    if args.output is not None:
        write_text_atomic(args.output,
                          "".join(json.dumps(r) + "\n" for r in run.records))
    return run.status()


def batchable(args) -> bool:
    """Whether images of one size share a scene (sphere and light given, one
    model and set of free colours)."""
    return (args.sphere != "auto" and args.light != "auto"
            and "auto" not in (args.model, args.free))


def _prepared(run, path) -> PreparedImage | None:
    run.progress.show(path)
    try:
        return prepare_image(path, run.args)
    except Failure as failure:
        run.fail(str(failure))
        return None


def _fit_one_by_one(run) -> None:
    for path in run.args.images:
        if run.finished:
            return
        prepared = _prepared(run, path)
        if prepared is not None:
            _fit_scene(run, [prepared])


def _fit_scenes(run) -> None:
    """Read every image, then fit those of each size together."""
    scenes: dict[tuple, list[PreparedImage]] = {}
    held = 0
    for path in run.args.images:
        prepared = _prepared(run, path)
        if prepared is None:
            continue
        scenes.setdefault(prepared.loaded.shape, []).append(prepared)
        held += prepared.loaded.linear.nbytes
        if held > BATCH_BYTES:
            for group in scenes.values():
                _fit_scene(run, group)
            scenes, held = {}, 0
    for group in scenes.values():
        if run.finished:
            return
        _fit_scene(run, group)


def _fit_scene(run, group) -> None:
    """Fit images of one scene; a group that runs out of memory is fitted again
    image by image, so that only those that do not fit are errors."""
    if len(group) > 1:
        run.progress.show(f"fitting {len(group)} images")
    try:
        records = _records(group, run.args, run.fit_context())
    except Exception as exc:  # noqa: BLE001 - sorted below; a bug is re-raised
        if _out_of_memory(exc) and len(group) > 1:
            for prepared in group:
                _fit_scene(run, [prepared])
            return
        if not (_out_of_memory(exc) or isinstance(exc, ValueError | TypeError
                                                  | RuntimeError)):
            raise
        problem = ("out of memory while fitting it" if _out_of_memory(exc)
                   else f"the fit failed ({exception_text(exc)})")
        for prepared in group:
            run.fail(f"{prepared.path}: {problem}")
        return
    for record in records:
        run.emit(record)


def _out_of_memory(exc) -> bool:
    """A MemoryError, or XLA's failure to allocate (RESOURCE_EXHAUSTED)."""
    return isinstance(exc, MemoryError) or (
        isinstance(exc, RuntimeError) and "RESOURCE_EXHAUSTED" in str(exc)
    )


def _fit_context(args) -> dict:
    configure_jax(args.no_cache)
    import fitshade as fs

    from ..models import model_named
    from ..solvers import solver_named

    specular = "grey" if args.free == "grey" else "rgb"
    return dict(
        fs=fs, solver=solver_named(args.solver),
        model=None if args.model == "auto" else model_named(args.model),
        free=fs.Free(specular=specular, light=args.light == "auto"),
    )


def _scene(fs, prepared, fov):
    height, width = prepared.loaded.shape
    light = (fs.Directional(prepared.light) if prepared.light_position is None
             else fs.Point(prepared.light_position))
    if fov is None:
        return fs.Scene(width, height, fs.Sphere(*prepared.sphere), light=light)
    return fs.Scene(width, height, fs.SphereAt(prepared.centre), light=light,
                    camera=fs.Pinhole(fov))


def _records(group, args, context) -> list[dict]:
    """Fit images of one scene; one record per image, in order."""
    import jax
    import numpy as np

    fs = context["fs"]
    scene = _scene(fs, group[0], args.fov)
    if "auto" in (args.model, args.free):
        return [_selected(prepared, scene, args, context) for prepared in group]
    options = dict(solver=context["solver"], free=context["free"],
                   max_steps=args.max_steps,
                   supersample=args.supersample)
    started = time.perf_counter()
    if len(group) == 1:
        (prepared,) = group
        result = fs.fit(prepared.loaded.linear, scene, context["model"],
                        exclude=prepared.exclude, **options)
        results = [jax.tree_util.tree_map(np.asarray, result)]
    else:
        batch = fs.fit_batch(np.stack([p.loaded.linear for p in group]), scene,
                             context["model"],
                             exclude=np.stack([p.exclude for p in group]), **options)
        # One transfer to the host per field, then slices of NumPy arrays.
        host = jax.tree_util.tree_map(np.asarray, batch)
        results = [jax.tree_util.tree_map(lambda leaf, k=k: leaf[k], host)
                   for k in range(len(group))]
    share = (time.perf_counter() - started) / len(group)
    return [fit_record(prepared, result, args, prepared.seconds + share)
            for prepared, result in zip(group, results)]


def _selected(prepared, scene, args, context) -> dict:
    """`--model auto` / `--free auto`: score every candidate, fit the chosen one."""
    from ..selection import freedoms, select, to_json

    fs = context["fs"]
    models = ((fs.Phong(), fs.Blinn()) if args.model == "auto"
              else (context["model"],))
    free = (freedoms(light=args.light == "auto") if args.free == "auto"
            else context["free"])
    started = time.perf_counter()
    selection = select(prepared.loaded.linear, scene, models=models, free=free,
                       exclude=prepared.exclude, solver=context["solver"],
                       max_steps=args.max_steps,
                       supersample=args.supersample)
    seconds = prepared.seconds + time.perf_counter() - started
    record = fit_record(prepared, selection.fit, args, seconds)
    best = selection.best
    record["model"] = best.name
    record["free"] = dict(specular=best.free.specular,
                          diffuse=best.free.diffuse, ambient=best.free.ambient)
    record["selection"] = to_json(selection)
    return record
