"""ase_granular.interrupts: a Ctrl-C deferred out of compiled code's boxing is raised once,
never lost, and the guard always puts the previous SIGINT handler back."""
import signal
import sys
import threading
import time

import pytest

from ase_granular import interrupts


def _numba_unpickle():
    """Stands for numba's boxing of a result, where the handler defers an interrupt (the
    handler recognises it by this name on the stack)."""
    interrupts._on_sigint(signal.SIGINT, sys._getframe())


def _no_second_interrupt(seconds):
    try:
        time.sleep(seconds)      # a voided timer fires meanwhile: nothing may follow
    except KeyboardInterrupt:
        pytest.fail("a second KeyboardInterrupt after the guarded block")


@pytest.fixture(autouse=True)
def _python_handler():
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("needs Python's own SIGINT handler in the main thread")


def test_an_interrupt_deferred_at_the_end_of_the_block_is_raised_there_once():
    """The timer that would hand the interrupt on runs after the block (a loaded machine):
    before, the interrupt was lost (FIRE went on running after a Ctrl-C)."""
    with pytest.raises(KeyboardInterrupt):
        with interrupts.safe_interrupts():
            _numba_unpickle()            # deferred; the block ends before its 10 ms timer
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    _no_second_interrupt(0.2)


def test_a_deferred_interrupt_is_raised_inside_a_block_that_goes_on():
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts.safe_interrupts():
            _numba_unpickle()
            time.sleep(5.0)              # the timer's interrupt ends this sleep
            reached.append(True)
    assert not reached
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    _no_second_interrupt(0.2)


def test_an_interrupt_outside_the_boxing_is_raised_at_once_and_nested_guards_are_free():
    with pytest.raises(KeyboardInterrupt):
        with interrupts.safe_interrupts():
            with interrupts.safe_interrupts():     # nested: leaves the outer's handler
                assert signal.getsignal(signal.SIGINT) is interrupts._on_sigint
                interrupts._on_sigint(signal.SIGINT, sys._getframe())
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    _no_second_interrupt(0.1)


def test_a_deferred_interrupt_does_not_outlive_its_block_into_the_next():
    """A block that ends by its own KeyboardInterrupt takes the deferral with it: the next
    guarded block is not interrupted by the first one's timer."""
    with pytest.raises(KeyboardInterrupt):
        with interrupts.safe_interrupts():
            _numba_unpickle()
            raise KeyboardInterrupt
    with interrupts.safe_interrupts():
        _no_second_interrupt(0.2)


def test_sigint_ignored_ignores_ctrl_c_inside_and_puts_the_handler_back():
    with interrupts.sigint_ignored():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        signal.raise_signal(signal.SIGINT)      # ignored: nothing raised, inside or after
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with interrupts.sigint_ignored(False):     # asked not to: Python's handler stays
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    _no_second_interrupt(0.1)


def test_sigint_deferred_raises_ctrl_c_once_when_its_block_ends():
    with interrupts.sigint_deferred():
        pass                                    # no Ctrl-C: nothing raised
    steps = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts.sigint_deferred():
            for _ in range(2):
                signal.raise_signal(signal.SIGINT)
                steps.append("went on")         # the block is not cut short
    assert steps == ["went on", "went on"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    _no_second_interrupt(0.1)
