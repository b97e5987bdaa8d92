"""infoctl.linalg.qr by LAPACK dgeqrt against numpy's dgeqrf QR, and that it lets other threads run."""

import sys
import threading
import time

import numpy as np
import pytest

from infoctl import linalg


@pytest.mark.parametrize("shape", [(2025, 225), (300, 40), (40, 300), (7, 7), (1, 5), (5, 1)])
def test_qr_equals_numpys_householder_qr(shape):
    rng = np.random.default_rng(sum(shape))
    # columns of very different scales, as the whitened stacks of the information model have
    A = rng.standard_normal(shape) * np.logspace(0, 5, shape[1])
    (R,) = linalg.qr(A, mode="r")
    ref = np.linalg.qr(A, mode="r")
    assert R.shape == ref.shape == (min(shape), shape[1])
    assert np.all(np.tril(R, -1) == 0.0)
    # the same reflectors (dlarfg's sign convention): the same R to round-off
    np.testing.assert_allclose(R, ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_allclose(R.T @ R, A.T @ A, rtol=0, atol=1e-12 * np.abs(A.T @ A).max())


def test_qr_of_an_empty_and_a_c_or_fortran_matrix():
    assert linalg.qr(np.zeros((0, 3)))[0].shape == (0, 3)
    A = np.random.default_rng(1).standard_normal((50, 20))
    np.testing.assert_array_equal(linalg.qr(A)[0], linalg.qr(np.asfortranarray(A))[0])
    with pytest.raises(ValueError, match="infs or NaNs"):
        linalg.qr(np.full((3, 2), np.nan))


def main_thread_progress_during(factorise) -> int:
    """How far a Python loop in this thread counts while another thread is inside ``factorise``
    (10 calls): close to nothing when the factorisation holds the GIL."""
    A = np.random.default_rng(2).standard_normal((2025, 225))
    inside, done = threading.Event(), threading.Event()

    def work():
        for _ in range(10):
            inside.set()
            factorise(A)
            inside.clear()
            time.sleep(0.002)  # let the main thread take the GIL back between calls
        done.set()

    th = threading.Thread(target=work)
    n = 0
    # a short switch interval: with a factorisation that holds the GIL, the main thread then
    # gets it only for moments between the worker's calls, not for 5 ms at a time
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    try:
        th.start()
        while not done.is_set():
            if inside.is_set():
                n += 1
        th.join()
    finally:
        sys.setswitchinterval(interval)
    return n


@pytest.mark.skipif(linalg.lapack_geqrt() is None, reason="numpy has no bundled OpenBLAS")
def test_qr_releases_the_gil():
    """The main thread keeps running while another thread factorises (numpy's QR holds the GIL
    through a whole factorisation: the reference count, measured in the same run)."""
    # up to three tries: on a loaded machine the two threads may not get two cores at once
    counts = []
    for _ in range(3):
        released = main_thread_progress_during(lambda A: linalg.qr(A))
        held = main_thread_progress_during(lambda A: np.linalg.qr(A, mode="r"))
        counts.append((released, held))
        # the held count is the main thread running on between setting the flag and entering
        # the factorisation
        if released > 5 * max(held, 1000):
            break
    else:
        raise AssertionError(f"(released, held) main-thread counts: {counts}")
