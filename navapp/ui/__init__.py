"""navapp.ui"""
