"""Least-restrictive supervisors (eq. (3)-(4), Thm. 2); see docs/architecture.md."""

from hmhs.supervisor.grid import GridDecision, GridSupervisor
from hmhs.supervisor.order import OrderSupervisor, Supervisor, SupervisorDecision

__all__ = [
    "GridDecision",
    "GridSupervisor",
    "OrderSupervisor",
    "Supervisor",
    "SupervisorDecision",
]
