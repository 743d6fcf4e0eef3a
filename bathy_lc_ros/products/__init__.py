"""What a run gives people to look at: the report (report.py), PNG figures (figures.py), the corrected gridded
map (grid.py) and what a viewer draws (viewer.py: closure markers, the corrected map cloud)."""
