"""Hybrid patterns: a gait's ordered phases, the guard ending each and the reset after it.

A phase is a mode (which feet are pinned, which legs have thrust on) and ends at one event:

    touchdown(leg):  foot height y_f = 0, reached moving down         reset: impulse map (3.11)
    thrust(leg):     leg length rate dl = 0, reached from compression  reset: rest l_0 -> l_0 + l_thrust
    liftoff(leg):    vertical contact force lambda_y = 0, from above   reset: rest back to l_0
                                                                      (massless legs: held length)
    apex:            body vertical velocity dy = 0, falling next       (the Poincare section)

An event may name several legs that switch together (in-phase gaits). A pattern is written as
its event list; the phases follow by applying the events in turn from the section's mode. The
section (the body apex) may lie in any contact state: a leg is in stance there when its last
event in the list is a touchdown or thrust (with 'swap': its partner's last event), so
'events:TD_L LO_R Apex swap' is walking (apex in single stance on R, double support, no
flight). Symmetry:

    'swap'  the pattern is a half stride; periodicity is x_end = S x_start with S the model's
            symmetry (Model.leg_symmetry: a declared signed permutation of the states, or legs
            R <-> L by default; single-stance symmetric gaits, MODELS.md)
    'tied'  the orbit is invariant under S (in-phase gaits): x = S x, so the partner leg's
            states follow from the first leg's (with the signs of S)

Events name legs by the model's leg names: TD_F, LO_hind; several legs switching together are
joined by '+' (TD_F+H), or written side by side when every leg name is one letter (TD_RL).
"""
from __future__ import annotations

import dataclasses
import re

from .errors import ModelError
from .modelinfo import NumericModel as Model, leg_index

_SHORT = {"TD": "touchdown", "Thrust": "thrust", "LO": "liftoff", "Apex": "apex"}
_LONG = {v: k for k, v in _SHORT.items()}

MIN_SWING_FRACTION = 0.5   # a swing foot through the ground lands only after this fraction of
                           # its phase's scheduled duration (the gait's schedule)


@dataclasses.dataclass(frozen=True)
class Event:
    kind: str
    legs: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        if self.kind == "apex":
            return "Apex"
        join = "".join if all(len(l) == 1 for l in self.legs) else "+".join
        return _LONG[self.kind] + ("_" + join(self.legs) if self.legs else "")


@dataclasses.dataclass(frozen=True)
class Phase:
    contact: frozenset
    thrust: frozenset
    end: Event

    def flags(self, leg_names: list[str]) -> tuple[list[float], list[float]]:
        return ([1.0 if n in self.contact else 0.0 for n in leg_names],
                [1.0 if n in self.thrust else 0.0 for n in leg_names])


@dataclasses.dataclass
class HybridPattern:
    """A gait's event sequence for one model, from apex to apex (or half-stride)."""

    name: str
    model: Model
    phases: list[Phase]
    symmetry: str | None = None
    may_vanish: frozenset = frozenset()   # phases whose duration may be zero (a split event's
                                          # later legs: written '=TD_L' in an event list)

    @property
    def section_contact(self) -> frozenset:
        """Legs in stance at the section (the body apex that starts the pattern)."""
        return self.phases[0].contact

    @property
    def events(self) -> list[Event]:
        return [ph.end for ph in self.phases]

    def phase_after(self, k: int) -> Phase:
        """The phase that follows the event ending phase k (the first after the last)."""
        return self.phases[(k + 1) % len(self.phases)]

    def guard(self, funcs, k: int, x, p):
        """Signed guard g(x) of phase k: positive during the phase, crossing zero downwards at
        its event. apex: dy; touchdown: foot height y_f; thrust: -dl (compression ends);
        liftoff: the vertical contact force lambda_y. `funcs` is a CompiledModel or its
        SymbolicFunctions; x and p numeric or symbolic."""
        m = self.model
        phase = self.phases[k]
        event = phase.end
        if event.kind == "apex":
            return x[m.nq + m.q.index(m.vertical)]
        legs = m.leg_names
        i = legs.index(event.legs[0])
        if event.kind == "touchdown":
            return funcs.functions["legs"](x, p)[leg_index(i, "foot_y")]
        if event.kind == "thrust":
            return -funcs.functions["legs"](x, p)[leg_index(i, "length_rate")]
        c, s = phase.flags(legs)
        return funcs.mode("contact_force", c)(x, p, s)[2 * i + 1]

    def reset(self, funcs, k: int, x, p):
        """x+ = Delta(x-) at the event ending phase k: the impulse map (3.11) at touchdown,
        the liftoff map, else the identity."""
        event = self.phases[k].end
        legs = self.model.leg_names
        if event.kind == "touchdown":
            c, _ = self.phase_after(k).flags(legs)
            return funcs.mode("impact", c)(x, p)
        if event.kind == "liftoff":
            mask = [1.0 if n in event.legs else 0.0 for n in legs]
            return funcs.functions["liftoff"](x, p, mask)
        return x

    @property
    def event_names(self) -> list[str]:
        """Event names; a one-leg model's names drop the leg suffix (TD, Thrust, LO, Apex)."""
        names = [e.name for e in self.events]
        if len(self.model.legs) == 1:
            names = [n.split("_")[0] for n in names]
        return names

    @property
    def spec(self) -> str:
        """The pattern as an event list, 'events:TD_R =TD_L LO_R =LO_L Apex swap', accepted
        wherever a gait name is (a family found by the tool is solved and continued by it)."""
        tokens = [("=" if k in self.may_vanish else "") + e.name
                  for k, e in enumerate(self.events)]
        return "events:" + " ".join(tokens + ([self.symmetry] if self.symmetry else []))

    @classmethod
    def from_events(cls, model: Model, name: str, events: list[str],
                    symmetry: str | None = None) -> "HybridPattern":
        """Build phases from event names like 'TD_R', 'Thrust_R', 'LO_RL', 'Apex'.

        For a one-leg model the leg suffix may be left out ('TD', 'Thrust', 'LO'). A token
        '=TD_L' marks an event that may coincide with the one before (its phase may have zero
        duration: the later leg of a split simultaneous event).
        """
        legs = model.leg_names
        phases = []
        vanish = set()
        parsed = []
        for k, token in enumerate(events):
            if token.startswith("="):
                if k == 0:
                    raise ModelError(f"pattern {name}: the first event cannot coincide with "
                                     "the one before")
                vanish.add(k)
                token = token[1:]
            parsed.append((token, _parse_event(token, legs)))
        if symmetry not in (None, "swap", "tied"):
            raise ModelError(f"pattern {name}: unknown symmetry {symmetry!r}")
        contact, thrust = section_mode([ev for _, ev in parsed], legs,
                                       _partners(model, legs) if symmetry == "swap" else None)
        for token, ev in parsed:
            phases.append(Phase(frozenset(contact), frozenset(thrust), ev))
            for leg in ev.legs:
                if ev.kind == "touchdown":
                    if leg in contact:
                        raise ModelError(f"pattern {name}: {token}: leg {leg} already in stance")
                    contact.add(leg)
                elif ev.kind == "thrust":
                    if leg not in contact or leg in thrust:
                        raise ModelError(f"pattern {name}: {token}: leg {leg} not in stance "
                                         "or thrust already on")
                    if leg not in model.thrust_legs:
                        raise ModelError(f"pattern {name}: {token}: leg {leg} of model "
                                         f"{model.name} has no thrust (no spring rest uses "
                                         f"its thrust switch)")
                    thrust.add(leg)
                elif ev.kind == "liftoff":
                    if leg not in contact:
                        raise ModelError(f"pattern {name}: {token}: leg {leg} not in stance")
                    contact.discard(leg)
                    thrust.discard(leg)
        if not phases or phases[-1].end.kind != "apex":
            raise ModelError(f"pattern {name}: must end at Apex")
        if symmetry is not None:
            sym = model.leg_symmetry()  # raises if there is none or it is not a symmetry
            if symmetry == "tied":
                for ph in phases:
                    for leg in ph.end.legs:
                        if sym.leg(leg) not in ph.end.legs:
                            raise ModelError(
                                f"pattern {name}: 'tied' needs event {ph.end.name} to name leg "
                                f"{sym.leg(leg)} too (the partner of {leg} under {sym.name})")
        return cls(name, model, phases, symmetry, frozenset(vanish))


def _partners(model: Model, legs: list[str]) -> dict[str, str]:
    """The leg exchanged with each leg by the half-stride swap (the model's declared symmetry,
    else R <-> L)."""
    sym = model.leg_symmetry()
    return {leg: sym.leg(leg) for leg in legs}


def section_mode(events: list[Event], legs: list[str],
                 partner: dict[str, str] | None = None) -> tuple[set, set]:
    """(contact, thrust) at the section, from each leg's last event in the list: touchdown ->
    stance, thrust -> stance with thrust on, liftoff or none -> flight. For a half-stride
    ('swap') the state of leg i at the start is that of its partner at the end."""
    last: dict[str, str] = {}
    for ev in events:
        for leg in ev.legs:
            last[leg] = ev.kind
    contact, thrust = set(), set()
    for leg in legs:
        kind = last.get(partner[leg] if partner else leg)
        if partner and partner[leg] not in last:
            kind = last.get(leg)     # the partner keeps its state: so, by the swap, does leg
        if kind in ("touchdown", "thrust"):
            contact.add(leg)
        if kind == "thrust":
            thrust.add(leg)
    return contact, thrust


def _parse_event(token: str, legs: list[str]) -> Event:
    m = re.match(r"^(TD|Thrust|LO|Apex)(?:_([\w+]+))?$", token)
    if not m:
        raise ModelError(f"unknown event {token!r} (use TD_<leg>, Thrust_<leg>, LO_<leg>, Apex)")
    kind = _SHORT[m.group(1)]
    if kind == "apex":
        return Event("apex")
    suffix = m.group(2)
    if suffix is None:
        if len(legs) != 1:
            raise ModelError(f"event {token!r} must name a leg of {', '.join(legs)}")
        return Event(kind, (legs[0],))
    if suffix in legs:
        return Event(kind, (suffix,))
    # several legs together: LO_F+H, or one-letter legs side by side: LO_RL
    chosen = suffix.split("+") if "+" in suffix else [c for c in suffix]
    if all(c in legs for c in chosen) and len(set(chosen)) == len(chosen):
        return Event(kind, tuple(chosen))
    raise ModelError(f"event {token!r}: unknown leg {suffix!r} (legs: {', '.join(legs)})")


def standard_events(model: Model, legs) -> list[str]:
    """Touchdown, (thrust,) liftoff for the given legs (a name or a list), then apex."""
    legs = [legs] if isinstance(legs, str) else list(legs)
    token = Event("touchdown", tuple(legs)).name.split("_", 1)[1]
    ev = [f"TD_{token}"]
    if all(l in model.thrust_legs for l in legs):
        ev.append(f"Thrust_{token}")
    ev += [f"LO_{token}", "Apex"]
    return ev


def pattern_for(model: Model, kind: str) -> HybridPattern:
    """Named pattern families: 'hop' (one leg, or every leg in phase: tied by the model's
    symmetry for two legs), 'single_stance' (the first leg, then its partner under the
    symmetry: a 'swap' half stride)."""
    legs = model.leg_names
    if kind == "hop":
        if len(legs) == 1:
            return HybridPattern.from_events(model, "hop", standard_events(model, legs[0]))
        sym = "tied" if len(legs) == 2 else None
        return HybridPattern.from_events(model, "in_phase", standard_events(model, legs), sym)
    if kind == "single_stance":
        if len(legs) != 2:
            raise ModelError(f"pattern single_stance needs two legs (model {model.name} has "
                             f"{len(legs)}): write an event list")
        return HybridPattern.from_events(model, "single_stance", standard_events(model, legs[0]),
                                         "swap")
    if kind.startswith("events:"):
        tokens = kind[len("events:"):].split()
        sym = None
        if tokens and tokens[-1] in ("swap", "tied"):
            sym = tokens.pop()
        return HybridPattern.from_events(model, "custom", tokens, sym)
    raise ModelError(f"unknown pattern {kind!r} (model {model.name}): 'hop', 'single_stance' or "
                     "an event list 'events:...'")
