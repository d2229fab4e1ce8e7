"""Ultrasound elastography (strain images to modulus maps): a placeholder for a later stage, not yet implemented."""
