"""Telemetry off the control thread: the loop's publisher (`publish`), the writer process
(`writer`) and the Rerun recording it writes (`recording`)."""
