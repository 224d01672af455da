"""navapp.imaging"""
