"""The compiled programs of the controller's methods: shared ones (one compilation per
controller configuration, the controller passed as an argument) and a controller's own
(its leaves closed over, made on first use and kept on the instance), and the silencing of
the backend's warning for donated buffers it cannot reuse.
"""

from __future__ import annotations

import warnings

import jax

from .kernel import next_action, observe, result, should_continue, step

step_jit = jax.jit(step)
donating_step_jit = jax.jit(step, donate_argnums=(1,))


def quiet_donation(fn, *args):
    """``fn(*args)`` for a program that donates buffers. A backend that cannot use donated
    buffers (the CPU, for some of them) says so in one UserWarning per compilation; that
    warning, and only it, is silenced here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=DONATION_WARNING, category=UserWarning)
        return fn(*args)


def donating_step(ctrl, state, action, prominence, x, y, width=float("nan")):
    """:func:`step` with ``state``'s buffers donated to the new state (the donation
    warning silenced: :func:`quiet_donation`)."""
    return quiet_donation(donating_step_jit, ctrl, state, action, prominence, x, y, width)


#: The per-controller programs of :func:`own_program`: name -> (function, donated args).
OWN = {"step": (step, ()), "donating_step": (step, (0,)),
           "next_action": (next_action, ()), "observe": (observe, ())}
#: The call of a controller instance from which :func:`own_program` gives its own
#: program (the first call for the rig loop's ``step``): a controller called a few times
#: (a test, a notebook cell) shares its configuration's compilation; one used sweep by
#: sweep compiles its own once.
OWN_AFTER = {"next_action": 8, "observe": 8}


def own_program(ctrl, name: str):
    """This controller's own jitted ``name`` (:data:`OWN`), its leaves closed over, made
    on first use and kept on the instance (``_programs``, not a PyTree leaf); None for a
    controller whose leaves are tracers (one inside a jit or vmap), which takes the shared
    programs (``step_jit`` ...).

    The shared programs take the controller as an argument, so that every controller of
    one configuration shares one compilation, but each call then passes the controller's
    every leaf (tables, quadrature, moments, stacked likelihood: 14-16 leaves, three of
    them Python floats) besides the state: that is most of a decision's cost on the host.
    The own program is the same function with those leaves as constants of the program
    (the same values and operations: the same results); it compiles once per controller
    instance, from its :data:`OWN_AFTER`-th call. (Measured on the 2-core CPU:
    docs/results.md, decision latency.)
    """
    programs = ctrl.__dict__.get("_programs")
    if programs is None:
        if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(ctrl)):
            return None
        programs = ctrl.__dict__["_programs"] = {}
    fn = programs.get(name)
    if fn is None:
        calls = programs[name, "calls"] = programs.get((name, "calls"), 0) + 1
        if calls < OWN_AFTER.get(name, 1):
            return None
        body, donate = OWN[name]
        fn = programs[name] = jax.jit(lambda *args, f=body: f(ctrl, *args),
                                      donate_argnums=donate)
    return fn


#: The start of JAX's warning for donated buffers a computation could not reuse.
DONATION_WARNING = "Some donated buffers were not usable"
next_action_jit = jax.jit(next_action)
observe_jit = jax.jit(observe)
should_continue_jit = jax.jit(should_continue)
result_jit = jax.jit(result)
