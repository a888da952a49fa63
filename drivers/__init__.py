"""Hardware adapters: one module per camera family and one for the pulse controller.

Vendor libraries are optional extras, imported only inside their adapter.
"""
