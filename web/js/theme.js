// Light and dark: the system's preference unless the user picked one with the toggle (remembered).

const THEME_KEY = 'discern.theme';
const dark = window.matchMedia('(prefers-color-scheme: dark)');

export function currentTheme() {
  return document.documentElement.dataset.theme || (dark.matches ? 'dark' : 'light');
}

function apply(theme, button) {
  if (theme) document.documentElement.dataset.theme = theme;
  else delete document.documentElement.dataset.theme;
  const isDark = currentTheme() === 'dark';
  if (button) {
    button.setAttribute('aria-pressed', String(isDark));
    button.textContent = isDark ? 'Light mode' : 'Dark mode';
  }
  // Canvas plots read colours from CSS variables; let them redraw.
  window.dispatchEvent(new CustomEvent('themechange'));
}

/** Wire the toggle button and apply the remembered choice. */
export function initTheme(button) {
  apply(localStorage.getItem(THEME_KEY), button);
  button.addEventListener('click', () => {
    const next = currentTheme() === 'dark' ? 'light' : 'dark';
    localStorage.setItem(THEME_KEY, next);
    apply(next, button);
  });
  dark.addEventListener('change', () => apply(localStorage.getItem(THEME_KEY), button));
}
