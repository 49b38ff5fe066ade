"""CAV controllers: observation of the platoon -> commanded accelerations."""
