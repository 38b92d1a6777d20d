"""The simulated quadrotor: dynamics (pure) and, with the processes issue, the Zenoh plant process."""
