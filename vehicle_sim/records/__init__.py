"""What the simulator loop records: the truth log of every tick and the loop's timing figures."""
