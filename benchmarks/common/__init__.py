"""What every suite uses: the machine a run was measured on, the render timer, the report assembly."""
