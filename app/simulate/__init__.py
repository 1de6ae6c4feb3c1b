"""The seed's Monte-Carlo computer-simulation study (Part II Section II, Tables 1-5, Fig. 9)."""
