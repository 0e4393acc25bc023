"""NC, no at-fault collision (docs/scoring.md section 3), on sparse contact lists.

The scorer finds the contacts (ego footprint and agent box overlapping at the same step, separating-axis
test, touching included) and passes one entry per contact. Each contact is classified as NAVSIM's
``get_collision_type`` does; the first rule that matches decides:

1. ego |speed| <= 0.05 m/s: not at fault (a stopped ego was hit);
2. a static object, or an agent whose |speed| at the first step it is present is <= 0.05 m/s: at fault
   (NAVSIM judges "stopped" from the agent as first seen, not at the contact);
3. agent behind the ego (angle from the ego heading to the direction from the ego rear axle to the agent's
   box centre > 150 degrees): not at fault (rear-ended);
4. the ego's front edge (the segment between its front corners) touches the agent box: at fault;
5. otherwise a lateral contact: at fault only if at that step the ego is in several lanes at once or off
   the drivable area (the scorer evaluates this flag lazily, only for lateral contacts).

An at-fault contact with a vehicle, pedestrian or cyclist gives 0, with a static object 0.5; NC is the
minimum over the plan's contacts (1 without any). After a not-at-fault contact the agent is ignored for the
rest of the plan (:func:`before_first_clear`). Which agents take part at all is the scorer's business: for
PDMS (v1.1) every agent, for EPDMS (v2) not those whose box touches the ego footprint at t = 0.
"""

from __future__ import annotations

import numpy as np

EGO_STOPPED_SPEED = 0.05
AGENT_STOPPED_SPEED = 0.05
BEHIND_ANGLE = np.deg2rad(150.0)

NOT_AT_FAULT, AT_FAULT, LATERAL = 0, 1, 2


def classify_contacts(
    ego_speed: np.ndarray,
    agent_speed: np.ndarray,
    agent_static: np.ndarray,
    relative_angle: np.ndarray,
    front_contact: np.ndarray,
) -> np.ndarray:
    """Contact categories: NOT_AT_FAULT, AT_FAULT, or LATERAL (at fault only with the lane / off-road flag).

    :param ego_speed: ego speed at the contact
    :param agent_speed: the agent's speed that decides "stopped": NAVSIM's, the one at the first step it is present
    :param agent_static: True for static objects
    :param relative_angle: angle from the ego heading to the agent centre, seen from the rear axle (rad; NaN
        where undefined, which is neither ahead nor behind)
    :param front_contact: True where the ego's front edge touches the agent box
    """
    cat = np.full(np.shape(ego_speed), LATERAL, dtype=np.int8)
    cat[front_contact] = AT_FAULT
    cat[relative_angle > BEHIND_ANGLE] = NOT_AT_FAULT
    cat[agent_static | (np.abs(agent_speed) <= AGENT_STOPPED_SPEED)] = AT_FAULT
    cat[np.abs(ego_speed) <= EGO_STOPPED_SPEED] = NOT_AT_FAULT
    return cat


def contact_values(category: np.ndarray, lateral_flag: np.ndarray, agent_static: np.ndarray) -> np.ndarray:
    """NC value of each contact: 1 (not at fault), 0 (at fault, road user) or 0.5 (at fault, static object)."""
    at_fault = (category == AT_FAULT) | ((category == LATERAL) & lateral_flag)
    return np.where(at_fault, np.where(agent_static, 0.5, 0.0), 1.0)


def before_first_clear(pair_key: np.ndarray, order: np.ndarray, clear: np.ndarray) -> np.ndarray:
    """Mask of the contacts that come no later than the first not-at-fault ("clear") contact of their
    (plan, agent) pair: after such a contact the agent is ignored for the rest of the plan.

    :param pair_key: (K,) integer id of the (plan, agent) pair of each contact
    :param order: (K,) time order of the contacts (step, or step and projection)
    :param clear: (K,) True for not-at-fault contacts
    """
    if not len(pair_key):
        return np.ones(0, dtype=bool)
    _, inv = np.unique(pair_key, return_inverse=True)
    first = np.full(inv.max() + 1, np.iinfo(np.int64).max)
    np.minimum.at(first, inv[clear], np.asarray(order, dtype=np.int64)[clear])
    return order <= first[inv]


def no_at_fault_collision(n_plans: int, plan_index: np.ndarray, values: np.ndarray) -> np.ndarray:
    """NC per plan: the minimum contact value (1 without contacts)."""
    nc = np.ones(n_plans)
    if len(plan_index):
        np.minimum.at(nc, plan_index, values)
    return nc
