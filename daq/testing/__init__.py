"""Test doubles of the hardware, for this project's tests and a user's own (the way
``ophyd_async.testing`` ships them): nothing in the product imports this package."""
