"""Writing results back out in other tools' formats (CommonRoad: :mod:`.commonroad`)."""
