"""MotorNet's muscle-driven arms as callosum bodies (GPL-3.0-or-later, like MotorNet)."""
