"""GDN dataset: procedural objects, antipodal candidates, PyBullet success labels, partial views."""
