"""The cell's state machine: states and transitions only.

Declared with python-statemachine as class attributes; the picture below is the whole machine
(python-statemachine can also draw it, ``statemachine.contrib.diagram``, with pydot, which is
not a dependency of this project). Guards (``cond=``) and transition
actions (``on=``) are names resolved on the listener, the :class:`~runtime.controller.core.
CellController`: guards there are side-effect-free predicates of the controller's state;
actions start motions. Every event is sent with a ``cause`` (who or what asked for it), and
the controller's ``after_transition`` logs it.

::

    idle --start--> homing --homed--> picking --picked--> selecting --selected--> placing
                                         ^                                          |
                                         +------------------placed-----------------+
                                         |                                          | placed
                                         +--boxes_replaced-- waiting_for_boxes <----+ (variant 2,
                                                                                       all full)
    placing/waiting_for_boxes --placed/boxes_replaced [shift_complete]--> stopped
    any active state --pause--> paused --resume [pause_cleared]--> the state it left
    any state but stopped --fault--> faulted --reset [robot_ready]--> idle
    any state but stopped --stop--> stopped (final)

*Active* states are homing, picking, selecting, placing and waiting_for_boxes: the robot is
working or about to. The 10 Hz learning samples are recorded in picking, selecting, placing
and waiting_for_boxes (the same spans as the simulated-episode recorder).
"""

from __future__ import annotations

from statemachine import State, StateMachine


class CellMachine(StateMachine):
    """The cell controller's states; see the module docstring for the picture."""

    idle = State(initial=True)
    homing = State()
    picking = State()
    selecting = State()  # the scheduler runs (Monte Carlo already started at the pick)
    placing = State()
    waiting_for_boxes = State()  # variant 2: all boxes full, the operator replaces them
    paused = State()
    faulted = State()
    stopped = State(final=True)

    start = idle.to(homing, cond="robot_ready", on="begin_homing")
    homed = homing.to(picking, on="begin_task")
    picked = picking.to(selecting, on="begin_selection")
    selected = selecting.to(placing, cond="decision_ready", on="begin_place")
    placed = (
        placing.to(stopped, cond="shift_complete")
        | placing.to(waiting_for_boxes, cond="boxes_all_full", on="begin_box_wait")
        | placing.to(picking, on="begin_task")
    )
    boxes_replaced = (
        waiting_for_boxes.to(stopped, cond="shift_complete")
        | waiting_for_boxes.to(picking, on="begin_task")
    )
    pause = (
        homing.to(paused) | picking.to(paused) | selecting.to(paused) | placing.to(paused)
        | waiting_for_boxes.to(paused)
    )
    resume = (
        paused.to(homing, cond="pause_cleared and paused_homing", on="resume_motion")
        | paused.to(picking, cond="pause_cleared and paused_picking", on="resume_motion")
        | paused.to(selecting, cond="pause_cleared and paused_selecting", on="resume_selection")
        | paused.to(placing, cond="pause_cleared and paused_placing", on="resume_motion")
        | paused.to(waiting_for_boxes, cond="pause_cleared and paused_waiting_for_boxes")
    )
    fault = (
        idle.to(faulted) | homing.to(faulted) | picking.to(faulted) | selecting.to(faulted)
        | placing.to(faulted) | waiting_for_boxes.to(faulted) | paused.to(faulted)
    )
    reset = faulted.to(idle, cond="robot_ready")
    stop = (
        idle.to(stopped) | homing.to(stopped) | picking.to(stopped) | selecting.to(stopped)
        | placing.to(stopped) | waiting_for_boxes.to(stopped) | paused.to(stopped)
        | faulted.to(stopped)
    )


ACTIVE_STATES = frozenset({"homing", "picking", "selecting", "placing", "waiting_for_boxes"})
RECORDING_STATES = frozenset({"picking", "selecting", "placing", "waiting_for_boxes"})
MOTION_STATES = frozenset({"homing", "picking", "placing"})
