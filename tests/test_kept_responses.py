"""Pixel responses found from outlines, kept between runs of the command
(`fitshade.cli.kept_responses`): a second run of the same pixels takes the kept
response; other pixels, another scene or other options find it again; a damaged
entry is found again and replaced."""

import json

import numpy as np
import pytest

import data_synth
import fitshade as fs
from fitshade.cli import kept_responses

SIZE = 64
SPHERE = (32.0, 31.0, 26.0)
SCENE = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional((0.3, 0.4, 1.0)))
OPTIONS = ("auto", "auto", False)


@pytest.fixture
def store(tmp_path):
    kept_responses.enable(str(tmp_path))
    yield tmp_path
    kept_responses.enable(None)


@pytest.fixture(scope="module")
def image():
    # Anti-aliased 2×2: what the outline tells is K = 2, known.
    return data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, alpha=30.0, specular=0.5, diffuse=0.4,
        light=(0.3, 0.4, 1.0), supersample=2).astype(np.float32)


@pytest.fixture(scope="module")
def response(image):
    return fs.pixel_response(image, SCENE)


class _Finder:
    """What finds the response (here the one `fs.pixel_response` found once),
    counting its calls."""

    def __init__(self, response):
        self.response, self.calls = response, 0

    def __call__(self):
        self.calls += 1
        return self.response


def test_the_same_pixels_take_the_kept_response(store, image, response):
    first = _Finder(response)
    found = kept_responses.found(image, SCENE, OPTIONS, first)
    assert first.calls == 1 and found.supersample == 2 and found.known
    assert len(list(store.glob("*.json"))) == 1
    again = _Finder(response)
    assert kept_responses.found(image.copy(), SCENE, OPTIONS, again) == found
    assert again.calls == 0


def test_other_pixels_scene_or_options_find_it_again(store, image, response):
    kept_responses.found(image, SCENE, OPTIONS, _Finder(response))
    other = image.copy()
    other[0, 0, 0] += 1e-3
    moved = fs.Scene(SIZE, SIZE, fs.Sphere(32.0, 31.0, 26.5), light=SCENE.light)
    for pixels, scene, options in ((other, SCENE, OPTIONS), (image, moved, OPTIONS),
                                   (image, SCENE, ("auto", "auto", True))):
        finder = _Finder(response)
        kept_responses.found(pixels, scene, options, finder)
        assert finder.calls == 1
    assert len(list(store.glob("*.json"))) == 4


@pytest.mark.parametrize("damage", [b"", b"{not json", b'{"supersample": 2}',
                                    b'{"supersample": 99, "known": true, "blur": 0.0, '
                                    b'"blur_stderr": 0.0}',
                                    b'{"supersample": 2, "known": true, "blur": -1.0, '
                                    b'"blur_stderr": 0.0}'])
def test_a_damaged_entry_is_found_again_and_replaced(store, image, response,
                                                     damage):
    kept_responses.found(image, SCENE, OPTIONS, _Finder(response))
    (entry,) = store.glob("*.json")
    entry.write_bytes(damage)
    finder = _Finder(response)
    assert kept_responses.found(image, SCENE, OPTIONS, finder) == response
    assert finder.calls == 1
    assert json.loads(entry.read_text())["supersample"] == 2


def test_nothing_is_kept_when_turned_off(tmp_path, image, response):
    kept_responses.enable(None)
    for _ in range(2):
        finder = _Finder(response)
        kept_responses.found(image, SCENE, OPTIONS, finder)
        assert finder.calls == 1
    assert not list(tmp_path.iterdir())
