"""The quarter car in one place: its equations, state space, transfer functions,
discretisation and simulation.

* :mod:`qcar_id.model.equations` -- the equations of motion written once
  (:func:`~qcar_id.model.equations.car`) and every matrix of the linear car derived
  from them (numpy, CasADi and forward-mode derivatives);
* :mod:`qcar_id.model.linear` -- the state space, transfer functions, frequency
  responses, modes, discretisation (the input holds) and the linear simulator.

Every public name of :mod:`qcar_id.model.linear` is importable from here, as before the
package existed (``from qcar_id.model import state_space``).  docs/model.md, "Where each
thing lives", names the module of every part.
"""

from .linear import (
    INPUTS,
    OUTPUTS,
    STATES,
    UNITS,
    AppendixMatrices,
    DiscreteModel,
    Mode,
    appendix_matrices,
    discretize,
    frequency_response,
    lti,
    modes,
    simulate,
    ss_frequency_response,
    state_space,
    to_control,
    transfer_function,
)

__all__ = [
    "INPUTS",
    "OUTPUTS",
    "STATES",
    "UNITS",
    "AppendixMatrices",
    "DiscreteModel",
    "Mode",
    "appendix_matrices",
    "discretize",
    "frequency_response",
    "lti",
    "modes",
    "simulate",
    "ss_frequency_response",
    "state_space",
    "to_control",
    "transfer_function",
]
