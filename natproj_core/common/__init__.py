"""What every part of natproj uses: errors and exit codes, number rules, process pools, fault
points for tests, box geometry and the run log."""
