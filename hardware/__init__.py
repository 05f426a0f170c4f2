"""The hardware runner (roadmap step 5): the chain, CAN and a safety gate in the test car, and a simulated car
behind CAN for tests (docs/hardware.md)."""
