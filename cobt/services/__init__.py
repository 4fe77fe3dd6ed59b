"""CoBT's zenoh services: the planner (learn, compose, query, explain on the knowledge base) and the
robot (execute trees on a simulated robot, publish status). See ``services/README.md``."""
