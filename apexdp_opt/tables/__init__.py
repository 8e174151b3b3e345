"""Cars as tables (MODEL.md §12): g-g-v diagrams, machine limits, a friction factor along the lap."""
