"""The factory as services: job records (durable, in the object store), live progress (Redis) and the
queue orchestration (RQ) that the API and the workers share. Nothing here imports the simulator."""
