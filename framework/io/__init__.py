"""Run output: VTK time series for ParaView, step history, summary."""
