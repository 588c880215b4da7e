"""The applications: the command line, campaigns, convergence studies, plots, renders, generated references."""
