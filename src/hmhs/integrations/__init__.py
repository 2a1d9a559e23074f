"""Integrations of hmhs with external simulators (SUMO: ``hmhs.integrations.sumo``)."""
