"""The system to run: instances, connections and rates, and the scenario files that define it."""
