"""Small helpers of the page's tests: the page address, DOM reads (polling: tests.support.waiting)."""

from __future__ import annotations

from urllib.parse import urlencode


def page_url(web: str, db_url: str, token: str, **params: object) -> str:
    """The page's address for a local database, settings in the fragment (never sent to a server)."""
    return web + "index.html#" + urlencode({"db": db_url, "auth": token, **params})


def open_page(driver, url: str) -> None:
    """Loads url as a new document (a URL differing only in its fragment would not reload), after
    dropping the console entries of the page before (e.g. its reconnections to a stopped database)."""
    driver.get("about:blank")
    driver.get_log("browser")
    driver.get(url)


def text(driver, element_id: str) -> str:
    return driver.find_element("id", element_id).get_attribute("textContent").strip()


def data_state(driver) -> str:
    return driver.find_element("id", "data-state").get_attribute("data-state")


def sign_in(driver, email: str, password: str) -> None:
    """Fills the page's sign-in form and submits it."""
    form = driver.find_element("id", "signin")
    for name, value in (("email", email), ("password", password)):
        field = form.find_element("name", name)
        field.clear()
        field.send_keys(value)
    driver.find_element("id", "signin-button").click()
