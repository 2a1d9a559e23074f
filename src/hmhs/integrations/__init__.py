"""Integrations of hmhs with external simulators (SUMO: ``hmhs.integrations.sumo``; Gymnasium /
highway-env: ``hmhs.integrations.gymnasium``)."""
