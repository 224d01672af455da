"""navapp.igtl"""
